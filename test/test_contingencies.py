"""Contingency sets (spm_sim.contingencies): generated sets on case118, a user's file, and the
errors a bad file or an unknown bus/branch gives before anything runs."""

from __future__ import annotations

import pytest
import yaml

from spm_sim.case import load_case, resolve_case_dir
from spm_sim.contingencies import (
    LOAD_STEP_FRACTION,
    ContingencyError,
    contingency_set,
    islanded_buses,
)
from spm_sim.scenario import load_scenario

SCENARIO = "s2_fault_bus1"


@pytest.fixture(scope="module")
def base():
    return load_scenario(SCENARIO)


@pytest.fixture(scope="module")
def case118():
    return load_case(resolve_case_dir("case118"))


def test_bus_faults_is_one_bolted_fault_per_bus_cleared(base, case118):
    s = contingency_set("bus-faults", base)
    assert len(s) == case118.n_bus == 118
    c = s.select(["bus_fault:89"]).contingencies[0]
    assert c.is_fault
    assert c.events(0.2, 0.1) == [{"t": 0.2, "kind": "bus_fault", "bus": 89},
                                  {"t": pytest.approx(0.3), "kind": "fault_clear", "bus": 89}]


def test_n_1_faults_every_branch_that_can_trip_without_islanding(base, case118):
    s = contingency_set("n-1", base)
    assert len(s) + len(s.skipped) == case118.n_branch == 186
    skipped = dict(s.skipped)
    # bus 10 hangs on 9-10 alone, bus 9 on 8-9 and 9-10 (case118's radial ends)
    assert "[10]" in skipped["n-1:9-10:1"] and "[9, 10]" in skipped["n-1:8-9:1"]
    c = s.select(["n-1:89-92:1"]).contingencies[0]
    assert c.start == ({"kind": "bus_fault", "bus": 89},)
    assert {"kind": "line_outage", "from_bus": 89, "to_bus": 92, "circuit": 1} in c.clear
    # parallel circuits are told apart, both screened
    assert {"n-1:89-90:1", "n-1:89-90:2"} <= {c.id for c in s.contingencies}
    ids = [c.id for c in s.contingencies]
    assert len(set(ids)) == len(ids)


def test_islanding_is_found_by_connectivity(case118):
    rows = case118.find_branches(9, 10)
    assert islanded_buses(case118, rows) == [10]
    assert islanded_buses(case118, case118.find_branches(30, 38)) == []


def test_load_steps_drop_a_share_of_every_load_bus_and_have_no_clearing(base, case118):
    s = contingency_set("load-steps", base)
    assert len(s) == int((case118.bus["PD"] > 0).sum())
    c = s.contingencies[0]
    assert not c.is_fault and c.start[0]["fraction"] == LOAD_STEP_FRACTION
    assert c.events(0.2) == [{"t": 0.2, **c.start[0]}]


def test_gen_trip_trips_every_unit_once_without_clearing(base, case118):
    s = contingency_set("gen-trip", base)
    assert len(s) == 54 and s.skipped == []
    c = s.select(["gen_trip:10:1"]).contingencies[0]  # machine_05, 450 MW at bus 10
    assert not c.is_fault and c.kind == "gen-trip"
    assert c.events(0.2) == [{"t": 0.2, "kind": "gen_trip", "machine": 5}]
    assert "machine_05" in c.description and "450 MW" in c.description
    ids = [c.id for c in s.contingencies]
    assert len(set(ids)) == len(ids)
    assert [c.start[0]["machine"] for c in s.contingencies] == list(range(1, 55))


def test_gen_trip_ids_name_buses_and_skip_a_unit_alone_in_its_island(case118):
    import copy

    from spm_sim.contingencies import gen_trips

    case = copy.deepcopy(case118)
    case.branch["BR_STATUS"][case.find_branches(9, 10)] = 0  # bus 10 and its unit alone
    s = gen_trips(case)
    assert dict(s.skipped) == {"gen_trip:10:1": "tripping machine_05 leaves its part of the "
                                                "network (bus 10) without a unit"}
    assert len(s) == 53
    # two units at one bus are told apart by their order there
    case.gen["GEN_BUS"][1] = case.gen["GEN_BUS"][0]
    assert {"gen_trip:1:1", "gen_trip:1:2"} <= {c.id for c in gen_trips(case).contingencies}


def _write(tmp_path, doc) -> str:
    p = tmp_path / "mine.yaml"
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return str(p)


def test_a_users_file_gives_its_contingencies_in_order(base, tmp_path):
    path = _write(tmp_path, {"contingencies": [
        {"id": "f89_trip", "description": "fault at 89, open 89-92",
         "start": [{"kind": "bus_fault", "bus": 89}],
         "clear": [{"kind": "fault_clear", "bus": 89},
                   {"kind": "line_outage", "from_bus": 89, "to_bus": 92}]},
        {"id": "out_30_38", "start": [{"kind": "line_outage", "from_bus": 30, "to_bus": 38}]},
    ]})
    s = contingency_set(path, base)
    assert [c.id for c in s.contingencies] == ["f89_trip", "out_30_38"]
    assert s.contingencies[0].is_fault and not s.contingencies[1].is_fault
    sc = s.contingencies[0].scenario(base, 0.2, 0.08, 3.0)
    assert [(e.t, e.kind) for e in sc.events] == [
        (0.2, "bus_fault"), (pytest.approx(0.28), "fault_clear"),
        (pytest.approx(0.28), "line_outage")]
    assert sc.t_end == 3.0


@pytest.mark.parametrize(("doc", "message"), [
    ("contingencies: [", "not valid YAML"),
    ({"contingencies": []}, "non-empty list"),
    ({"contingencies": [{"id": "a", "start": [{"kind": "bus_fault", "bus": 9999}]}]},
     "bus 9999 does not exist"),
    ({"contingencies": [{"id": "a", "start": [
        {"kind": "line_outage", "from_bus": 1, "to_bus": 118}]}]}, "no branch 1-118"),
    ({"contingencies": [{"id": "a", "start": [{"kind": "gen_trip", "machine": 60}]}]},
     "machine index 1..54"),
    ({"contingencies": [{"id": "a", "start": [{"kind": "bus_fault", "bus": 1}]},
                        {"id": "a", "start": [{"kind": "bus_fault", "bus": 2}]}]},
     "appears twice"),
    ({"contingencies": [{"id": "a", "start": [{"t": 0.3, "kind": "bus_fault", "bus": 1}]}]},
     "take no 't'"),
    ({"contingencies": [{"id": "a", "start": [{"kind": "meteor", "bus": 1}]}]}, "meteor"),
    ({"contingencies": [{"id": "a", "begin": []}]}, "unknown key 'begin'"),
    ({"contingencies": [{"id": "bad id", "start": [{"kind": "bus_fault", "bus": 1}]}]},
     "expected a string of letters"),
    ({"contingencies": [{"id": "a"}]}, "'start' is missing"),
])
def test_a_bad_file_is_refused_with_what_is_wrong(base, tmp_path, doc, message):
    with pytest.raises(ContingencyError, match=message) as info:
        contingency_set(_write(tmp_path, doc), base)
    assert "mine" in str(info.value)


def test_an_unknown_set_or_id_is_refused(base, tmp_path):
    with pytest.raises(ContingencyError, match=r"one of .*bus-faults"):
        contingency_set("n-2", base)
    with pytest.raises(ContingencyError, match="cannot read"):
        contingency_set(str(tmp_path / "none.yaml"), base)
    with pytest.raises(ContingencyError, match="no contingency 'bus_fault:999'"):
        contingency_set("bus-faults", base).select(["bus_fault:999"])


def test_the_split_is_fixed_by_its_seed_and_each_ids_side_by_the_id_alone(base):
    s = contingency_set("n-1", base)
    train, test = s.split("train"), s.split("test")
    ids = {c.id for c in s.contingencies}
    tr, te = {c.id for c in train.contingencies}, {c.id for c in test.contingencies}
    assert tr | te == ids and not tr & te
    assert 0.35 < len(tr) / len(ids) < 0.65
    part = s.select(sorted(ids)[:40])  # a subset splits as the whole set does
    assert {c.id for c in part.split("train").contingencies} == tr & set(sorted(ids)[:40])
    assert {c.id for c in s.split("train", seed=31).contingencies} != tr
    with pytest.raises(ContingencyError, match="'train' or 'test'"):
        s.split("validation")
