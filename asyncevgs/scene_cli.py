"""``asyncevgs scene check``."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import tyro


@dataclass
class Check:
    """Validate a scene folder (rgb/, rgb_test/, events.<ext>, scene.json, gt/cameras.json).

    Lists what is there and reports every problem found in one pass; exits 1 if there are problems.
    """

    dir: tyro.conf.Positional[Path]
    """The scene folder."""
    json: bool = False
    """Print the report as one JSON object."""
    no_scan: bool = False
    """Do not decode the whole event file (faster; order and coordinates are then not checked)."""

    def run(self) -> int:
        from asyncevgs.scene import check_scene

        rep = check_scene(self.dir, scan_events=not self.no_scan)
        if self.json:
            print(
                json.dumps(
                    {"root": rep.root, "ok": rep.ok, "listing": rep.listing, "problems": rep.problems, "summary": rep.summary},
                    indent=2,
                )
            )
        else:
            print(f"scene {rep.root}")
            for line in rep.listing:
                print(f"  {line}")
            if rep.ok:
                print("OK: no problems found")
            else:
                print(f"{len(rep.problems)} problem(s):")
                for p in rep.problems:
                    print(f"  - {p}")
        return 0 if rep.ok else 1


# a one-member Union collapses in tyro, so the group names its subcommands in a dict (see cli.py)
COMMANDS = {"check": Check}
