"""The capture rigs, one registry (``fluonerf_ns.rigs.registry``)."""

from fluonerf_ns.rigs.registry import DEFAULT_RIG, RIGS, RigEntry, RigName, rig_entry

__all__ = ["DEFAULT_RIG", "RIGS", "RigEntry", "RigName", "rig_entry"]
