"""Controller kinds as plug-ins (aec_node.kinds, docs/writing_a_controller.md): the example
package (examples/spm_pss) and test-only faulty kinds installed into a temporary venv on top
of this one, found by name, run offline, through ROS (54 processes and composed) and in eig;
a kind whose law raises, returns NaN or nothing is a counted rejection, not a crash; an
unknown kind lists the installed ones; the built-in kinds are registered like any other."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from aec_node import kinds
from aec_node import settings as settings_module
from aec_node.controllers import make_controller
from aec_node.settings import settings_from_dict
from spm_analysis import screen
from spm_analysis.screen_task import contingency_scenario
from spm_runtime.dds import free_domain_id, processes_in_domain
from spm_sim import controller_kinds
from spm_sim.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
EXAMPLE = REPO / "examples" / "spm_pss"
FAULTY = HERE / "data" / "faulty_kinds"
T_END = 0.6


# ----------------------------------------------------------------------------- no install
def test_the_built_in_kinds_are_registered_like_any_other():
    tree = ast.parse((REPO / "setup.py").read_text())
    groups = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            groups = ast.literal_eval(node.value)
    declared = dict(line.replace(" ", "").split("=") for line in
                    groups[controller_kinds.ENTRY_POINT_GROUP])
    assert declared == {k: v.replace(" ", "") for k, v in kinds.BUILTIN_CLASSES.items()}
    assert tuple(kinds.BUILTIN_CLASSES) == controller_kinds.BUILTIN_KINDS
    for name in controller_kinds.BUILTIN_KINDS:  # the fallback and the classes agree
        cls = kinds.controller_class(name)
        assert cls.kind == name
        expected = controller_kinds.BUILTIN_ROLES[name] == controller_kinds.REPLACES_EXCITER
        assert cls.replaces_exciter is expected


def test_a_kind_cannot_take_a_settings_group_or_scenario_key_as_its_name():
    assert set(settings_module._GROUPS) - {"aec", "rnc"} <= set(kinds.RESERVED_NAMES)
    assert {"kind", "machine", "default", "settings", "roles", "mixed"} <= set(
        kinds.RESERVED_NAMES)


def test_an_unknown_kind_lists_the_installed_ones():
    with pytest.raises(kinds.UnknownKindError, match=r"installed: aec, rnc, none"):
        make_controller("pid", {}, {}, 0.01)
    with pytest.raises(ScenarioError, match=r"'controllers.default'.*'aec', 'rnc', 'none'"):
        load_scenario("s2_fault_bus1").with_(controllers={"default": "pid"})
    with pytest.raises(ValueError, match="installed: aec, rnc, none"):
        settings_from_dict({"kind": "pid"})
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['pid'\].*installed controller"):
        settings_from_dict({"pid": {"k": 1.0}})


@pytest.mark.parametrize(("text", "what"), [
    ("aec,7=pid", "unknown controller kind 'pid'"),
    ("aec,99=rnc", "'99' is not a machine index 1..54"),
    ("aec,7", "'7' is not M=KIND"),
    ("7=aec", "the first part is the default"),
    ("aec,,rnc", "empty part"),
    ("aec,12-10=rnc", "'12-10'"),
])
def test_a_bad_assignment_is_refused_with_what_is_wrong(text, what):
    with pytest.raises(ValueError, match=what):
        kinds.assignment(text, 54)


def test_an_assignment_gives_every_machine_its_kind():
    got = kinds.assignment("aec,7=none,machine_09=rnc,10-12=rnc", 54)
    assert got[6] == "none" and got[8:12] == ["rnc"] * 4 and got.count("aec") == 49
    assert kinds.kind_label(got) == "mixed" and kinds.kind_label(["aec"] * 3) == "aec"


def test_the_plant_asks_each_kind_whether_it_replaces_the_exciter():
    sc = load_scenario("s2_fault_bus1").with_(exciter_input="controller_es")
    mixed = kinds.plant_scenario(sc.with_controller_kinds(["aec", "none"] + ["rnc"] * 52))
    assert mixed.controllers["roles"] == {"aec": "replaces_exciter", "none": "beside_exciter",
                                          "rnc": "replaces_exciter"}
    assert [mixed.keeps_exciter(j) for j in range(3)] == [False, True, False]
    with pytest.raises(ScenarioError, match=r"'controllers.roles.aec'.*'sideways'"):
        sc.with_(controllers={"default": "aec", "roles": {"aec": "sideways"}})


def test_a_screen_may_run_a_mixed_grid(tmp_path):
    def tasks(*controllers):
        args = screen.build_parser().parse_args([
            "s2_fault_bus1", "--set", "bus-faults", "--limit", "1", "--out", str(tmp_path),
            *(x for c in controllers for x in ("--controllers", c))])
        return screen.plan_tasks(args)[0]

    mixed, plain = tasks("aec,7=rnc,10-11=none", "aec")
    assert mixed.controller == "aec,7=rnc,10-11=none" and mixed.key != plain.key
    sc = contingency_scenario(mixed, 0.1, 1.0)
    assert [sc.controller_kind(j) for j in (0, 6, 9, 10, 11)] == [
        "aec", "rnc", "none", "none", "aec"]
    with pytest.raises(ValueError, match=r"--controllers aec,7=pid: unknown controller kind"):
        tasks("aec,7=pid")


# ----------------------------------------------------------------------------- installed
@pytest.fixture(scope="module")
def plugin_python(tmp_path_factory) -> Path:
    """A temporary venv on top of this one (its site-packages added with site.addsitedir,
    so the ROS wheels and this project are seen) with the example package and the faulty
    kinds installed by pip; removed at the end of the module."""
    venv = tmp_path_factory.mktemp("plugin_venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"], check=True,
                             capture_output=True, text=True).stdout.strip()
    base = sysconfig.get_paths()["purelib"]
    Path(purelib, "spm_base_venv.pth").write_text(f"import site; site.addsitedir({base!r})\n")
    for package in (EXAMPLE, FAULTY):
        build = venv / "build" / package.name  # pip builds in a copy: the tree stays clean
        shutil.copytree(package, build)
        done = subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-deps",
                               "--no-build-isolation", "--no-index", str(build)],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout + done.stderr
    yield python
    shutil.rmtree(venv, ignore_errors=True)


def plugin_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def probe(python: Path, *args: str) -> dict:
    done = subprocess.run([str(python), str(HERE / "kinds_probe.py"), *args], cwd=REPO,
                          env=plugin_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr[-4000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_example_package_is_found_by_name(plugin_python):
    found = probe(plugin_python, "discover")
    assert found["names"][:3] == ["aec", "rnc", "none"]
    assert {"pss", "raises", "nan", "nothing", "broken"} <= set(found["names"])
    assert found["pss"] == "spm_pss:SpeedPss" and found["pss_replaces_exciter"] is False
    assert "installed: aec, rnc, none" in found["unknown"] and "pss" in found["unknown"]
    assert "'pss'" in found["scenario_unknown"]
    assert "settings_schema (a dataclass with u_max) is required" in found["broken"]
    assert "unknown key(s) ['pss.bogus']" in found["section_unknown_key"]
    assert "pss: t_w, t_2 and t_4 must be > 0" in found["section_bad_value"]
    assert "k=5.0" in found["section"] and found["pss_source"] == ["spm_pss.py"]
    assert "pss" not in controller_kinds.kind_names()  # this interpreter: not installed


def test_evaluate_plans_a_plug_in_kind_in_each_reading(plugin_python):
    got = probe(plugin_python, "matrix")
    assert got["plan"] == ["none", "aec_a_recommended", "pss_a_recommended",
                           "aec_b_recommended", "pss_b_recommended"]
    assert "pss (a)" in got["labels"]
    for comp in got["comparisons"]:
        reading = comp["key"][1]
        assert comp["members"] == {"aec": f"aec_{reading}_recommended", "none": "none",
                                   "pss": f"pss_{reading}_recommended"}


def launch(python: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    domain = free_domain_id()
    done = subprocess.run([str(python), "-m", "spm_runtime.launcher", "s2_fault_bus1",
                           "--t-end", str(T_END), "--output", str(out), "--domain-id",
                           str(domain), *args], cwd=out.parent, env=plugin_env(),
                          capture_output=True, text=True, timeout=900)
    assert processes_in_domain(domain) == []
    assert done.returncode == 0, done.stdout + done.stderr[-4000:]
    assert "outcome: completed" in done.stdout and "missed deadlines 0," in done.stdout
    return done


def test_the_example_through_ros_composed_equals_its_offline_loop(plugin_python, tmp_path):
    out = tmp_path / "pss.mcap"
    done = launch(plugin_python, out, "--controller", "pss", "--composed")
    assert "controllers pss (composed)" in done.stdout
    got = probe(plugin_python, "compare", str(out), "pss", "controller_es", str(T_END))
    assert got["max_u"] > 1e-3 and got["label"] == "pss" and got["kinds_recorded"] == ["pss"]
    assert max(got["diffs"].values()) <= 1e-9, got["diffs"]


MIXED = "aec,7=pss,10-12=rnc,20=none,3=raises,4=nan,5=nothing"


def test_a_mixed_run_of_54_processes_with_failing_laws_equals_its_offline_loop(
        plugin_python, tmp_path):
    """Every controller started as `ros2 run spm_aec controller --ros-args -p kind:=NAME`
    would be (--spawn exec); the plant keeps the IEEE exciter of the PSS unit (controller_es:
    the PSS acts beside it); the failing laws' samples are rejections (u held) counted in
    the status messages, and the run completes."""
    out = tmp_path / "mixed.mcap"
    done = launch(plugin_python, out, "--controller", MIXED, "--exciter-input",
                  "controller_es", "--spawn", "exec")
    assert "controllers mixed (54 processes)" in done.stdout
    got = probe(plugin_python, "compare", str(out), MIXED, "controller_es", str(T_END))
    assert got["completed"] and got["label"] == "mixed"
    assert got["kinds_recorded"] == ["aec", "nan", "none", "nothing", "pss", "raises", "rnc"]
    assert max(got["diffs"].values()) <= 1e-9, got["diffs"]
    # the statuses carry each kind's diagnostics: the PSS's three states, the AEC's five
    assert got["status_estimates"]["pss"] == [3] and got["status_estimates"]["aec"] == [5]
    for kind in ("raises", "nan", "nothing"):
        f = got["faulty"][kind]
        assert f["offline_held_steps"] == list(range(4, round(T_END / 0.01) + 1, 5)), kind
        assert f["recorded_held_steps"] == f["offline_held_steps"], kind
        assert f["offline_rejected"] == len(f["offline_held_steps"]), kind
        assert f["held_equals_previous"] and f["status_rejected_match"], kind
        assert f["status_messages"] >= 5, kind


def test_eig_linearizes_a_plug_in_kinds_states(plugin_python, tmp_path):
    done = subprocess.run([str(plugin_python), "-m", "spm_analysis.cli", "eig", "s2_fault_bus1",
                           "--controller", "none,7=pss", "--no-sampled", "--no-figures",
                           "--out", str(tmp_path)], cwd=REPO, env=plugin_env(),
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr[-3000:]
    doc = json.loads((tmp_path / "eig.json").read_text())
    assert doc["n_states"]["controller"] == 3  # the PSS's three filter states
    assert doc["controller_kinds"][6] == "pss" and set(doc["controller_kinds"]) == {"none",
                                                                                    "pss"}
    text = (tmp_path / "eig.json").read_text()  # the states' names, among the participants
    assert "pss.pss_z1[7]" in text


def test_the_guide_quotes_the_example_as_it_is():
    guide = (REPO / "docs" / "writing_a_controller.md").read_text()
    code = (EXAMPLE / "spm_pss.py").read_text()
    assert f"```python\n{code}```" in guide
    assert "spm_pss" not in {p.name for p in REPO.glob("*")}  # not part of the project
