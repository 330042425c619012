"""Real captures in: a scene folder from a phone video and an event file (``asyncevgs capture``)."""
