"""The bank protocol the plant's analyses read (spm_sim.small_signal): which bank groups the
plant (spm_sim.spm_model.SPMModel) holds, what each bank state is called and whose it is,
and each bank's non-windup limits, without knowing the bank classes.

A bank group is an object with ``bank``, ``units`` (the machines, 0-based, in bank order)
and ``offset`` (its first state in x). A bank has ``n_states`` and, for names and machines,
one of: a ``state_labels()`` method; the exciter banks' unit-major ``state_names`` (per
unit) and ``state_offsets`` (spm_sim.exciters); a state-major ``STATE_ORDER`` with
``n_units`` (spm_sim.governors.Tgov1Bank); with ``n_units`` alone, state-major with
generic names. Limits: ``box_limits(...)`` taking per-unit keyword inputs it names (the
exciters' ifd, vt) and giving per-state (lower, upper), ±inf where free.
"""

from __future__ import annotations

import inspect

import numpy as np

# The plant's bank lists (spm_sim.spm_model) and what their states are called in StateInfo;
# a list of bank groups under another name (a new bank family) is found by bank_groups too.
BANK_FAMILIES = (("groups", "exciter"), ("governors", "governor"))


def bank_groups(model) -> list[tuple[str, object]]:
    """(family, group) of every bank group of the plant: its exciters, governors, and any
    other list attribute of groups (objects with bank, units and offset), so that a bank
    family added to SPMModel is linearized and named without changes here."""
    out = [(family, grp) for attr, family in BANK_FAMILIES for grp in getattr(model, attr, [])]
    known = {attr for attr, _ in BANK_FAMILIES}
    for attr, value in vars(model).items():
        if attr in known or not isinstance(value, list) or not value:
            continue
        if all(hasattr(g, "bank") and hasattr(g, "units") and hasattr(g, "offset")
               for g in value):
            out += [(attr.removesuffix("s"), grp) for grp in value]
    return out


def bank_states(bank) -> list[tuple[int, str]]:
    """(unit within the bank, state name) of each of a bank's ``n_states`` states, in the
    bank's order. The bank protocol, most specific first: a ``state_labels()`` method; the
    unit-major ``state_names`` (per unit) and ``state_offsets`` of the exciter banks
    (spm_sim.exciters); a state-major ``STATE_ORDER`` with n_states = len(STATE_ORDER)
    n_units (TGOV1: state k of unit i at k n_units + i); else state k of unit k mod n_units,
    named x<k div n_units> (state-major, as the governor banks stack their states)."""
    n = int(bank.n_states)
    if hasattr(bank, "state_labels"):
        return [(int(u), str(name)) for u, name in bank.state_labels()]
    if hasattr(bank, "state_names") and hasattr(bank, "state_offsets"):
        return [(i, str(name)) for i, names in enumerate(bank.state_names) for name in names]
    n_units = int(getattr(bank, "n_units", 0))
    order = tuple(getattr(bank, "STATE_ORDER", ()))
    if n_units and order and len(order) * n_units == n:
        return [(k % n_units, order[k // n_units]) for k in range(n)]
    if n_units and n % n_units == 0:
        return [(k % n_units, f"x{k // n_units}") for k in range(n)]
    return [(-1, f"x{k}") for k in range(n)]


def box_limits(grp, inputs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    """A bank's per-state (lower, upper) non-windup limits through its own ``box_limits``
    (the one place for its limit logic), given the per-machine inputs its signature names
    (exciters: ifd, vt; TGOV1: none; omega is offered too); None for a bank without
    limits."""
    fn = getattr(grp.bank, "box_limits", None)
    if fn is None:
        return None
    params = inspect.signature(fn).parameters
    return fn(**{k: v[grp.units] for k, v in inputs.items() if k in params})
