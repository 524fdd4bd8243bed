"""Controller kind names as the plant layer sees them: names and plant roles, no classes.

The one place for controller kinds is ``aec_node.kinds`` (their classes, settings schemas,
discovery and loading). The plant must not import controllers, yet scenario validation must
know which kind names exist and the plant must know, with ``exciter_input: controller_es``,
whether a unit's controller replaces its IEEE exciter. So this module reads the names of the
same entry points (``importlib.metadata``, group ``ENTRY_POINT_GROUP``) without loading any,
and the scenario carries each kind's role (``controllers.roles``, filled by
``aec_node.kinds.plant_scenario`` from the kinds' classes).

The project's own kinds (aec, rnc, none) are registered in setup.py like any other; they are
also known here by name, so an installation whose metadata predates the entry points (an
editable install not refreshed) still has them.
"""

from __future__ import annotations

import functools
from importlib import metadata

ENTRY_POINT_GROUP = "spm_aec.controllers"
BUILTIN_KINDS = ("aec", "rnc", "none")
# with exciter_input controller_es: E_fd = E_fd0 + u (the controller is the excitation
# system), or the unit's IEEE exciter stays and u enters at its summing junction
REPLACES_EXCITER = "replaces_exciter"
BESIDE_EXCITER = "beside_exciter"
ROLES = (REPLACES_EXCITER, BESIDE_EXCITER)
BUILTIN_ROLES = {"aec": REPLACES_EXCITER, "rnc": REPLACES_EXCITER, "none": BESIDE_EXCITER}


@functools.cache
def installed_entry_points() -> dict[str, metadata.EntryPoint]:
    """Name -> entry point of every installed controller kind (group ENTRY_POINT_GROUP), in
    name order; the first distribution on the path wins a name two of them give."""
    found: dict[str, metadata.EntryPoint] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, ep)
    return dict(sorted(found.items()))


def kind_names() -> tuple[str, ...]:
    """Every controller kind that can be named: the built-in ones first, then the installed
    packages' in name order."""
    return BUILTIN_KINDS + tuple(k for k in installed_entry_points() if k not in BUILTIN_KINDS)


def refresh() -> None:
    """Read the installed distributions again (after installing or removing a package)."""
    installed_entry_points.cache_clear()
