"""``drive()`` in a user's own SUMO: :mod:`persona_client.runtime.drive`, re-exported under the
name the server package's ``persona_client.sumo`` entry points declare."""

from __future__ import annotations

from persona_client.runtime.drive import Fleet, Step, drive, load_controller

__all__ = ["Fleet", "Step", "drive", "load_controller"]
