"""Event streams: one reader interface over every supported file format, and writers.

>>> with open_events("rec.raw") as r:
...     for ev in r.chunks(dt_us=10_000):
...         ...

Formats: Prophesee raw EVT 3.0 / 2.0 / 2.1, Prophesee .dat, DSEC-style HDF5, our HDF5 layout,
rpg text (also zipped), .npz, AEDAT4. Writers: our HDF5 layout and EVT 3.0 raw.
"""

from asyncevgs.events.base import EventReader, Events, Triggers

__all__ = ["EventReader", "EventWriter", "Events", "Triggers", "open_events", "write_events"]


def __getattr__(name: str):  # lazy, so that importing Events does not import h5py
    if name == "open_events":
        from asyncevgs.events.open import open_events

        return open_events
    if name in ("write_events", "EventWriter"):
        from asyncevgs.events import writers

        return getattr(writers, name)
    raise AttributeError(name)
