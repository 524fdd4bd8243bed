"""The package layout ROS 2 users rely on: ament index, `ros2 run` paths, a colcon build."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
EXECUTABLES = {"simulator", "controller", "controller_composed", "composed", "recorder",
               "launch_system", "spm_aec"}


def ros2_run_path(package: str, executable: str) -> Path:
    """Resolve an executable as `ros2 run` does (ros2run.api.get_executable_path)."""
    prefix = Path(get_package_prefix(package))
    candidate = prefix / "lib" / package / executable
    if not (candidate.is_file() and os.access(candidate, os.X_OK)):
        raise FileNotFoundError(f"no executable {executable} in {prefix / 'lib' / package}")
    return candidate


def test_both_packages_are_registered_in_the_ament_index():
    assert Path(get_package_prefix("spm_aec")) == VENV
    assert Path(get_package_prefix("spm_msgs")) == VENV
    share = Path(get_package_share_directory("spm_aec"))
    assert (share / "package.xml").is_file()
    msgs_share = Path(get_package_share_directory("spm_msgs"))
    assert (msgs_share / "msg" / "MachineMeasurement.msg").is_file()


def test_every_executable_is_where_ros2_run_looks_and_on_the_venv_path():
    found = {p.name for p in (VENV / "lib" / "spm_aec").iterdir() if os.access(p, os.X_OK)}
    assert found >= EXECUTABLES
    on_path = {name for name in EXECUTABLES if os.access(VENV / "bin" / name, os.X_OK)}
    assert on_path == EXECUTABLES


def test_an_executable_resolved_through_the_ament_index_runs():
    exe = ros2_run_path("spm_aec", "spm_aec")
    out = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("spm_aec ")


def test_package_manifests_are_format_3_with_consistent_names():
    import xml.etree.ElementTree as ET

    for path, name, build_type in ((REPO / "package.xml", "spm_aec", "ament_python"),
                                   (REPO / "msgs" / "package.xml", "spm_msgs", "ament_cmake")):
        root = ET.parse(path).getroot()
        assert root.get("format") == "3"
        assert root.findtext("name") == name
        assert root.find("export").findtext("build_type") == build_type
    assert "install_scripts=$base/lib/spm_aec" in (REPO / "setup.cfg").read_text()


def source_tree_copy(dest: Path) -> Path:
    """The tracked and untracked-but-not-ignored files of the repo, without build products."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        cwd=REPO, capture_output=True, check=True,
    ).stdout.decode().split("\0")
    for rel in filter(None, listed):
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    return dest


@pytest.mark.slow
def test_colcon_builds_both_packages_in_a_workspace(tmp_path):
    colcon = VENV / "bin" / "colcon"
    src = source_tree_copy(tmp_path / "src" / "spm_aec")
    env = {**os.environ, "AMENT_PREFIX_PATH": str(VENV), "CMAKE_PREFIX_PATH": str(VENV),
           "PATH": f"{VENV / 'bin'}{os.pathsep}{os.environ['PATH']}"}
    # the root is itself a package, so colcon does not descend into msgs/: name both paths
    result = subprocess.run(
        [str(colcon), "build", "--merge-install", "--base-paths", str(src / "msgs"), str(src),
         "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    install = tmp_path / "install"
    assert (install / "share/ament_index/resource_index/packages/spm_aec").is_file()
    assert (install / "share/ament_index/resource_index/packages/spm_msgs").is_file()
    for exe in EXECUTABLES:
        assert os.access(install / "lib" / "spm_aec" / exe, os.X_OK), exe
    # the workspace's own message module, not the venv's, imports and serializes
    python = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = install / "lib" / python / "site-packages"
    code = ("import spm_msgs, rclpy.serialization as s; from spm_msgs.msg import SystemSnapshot; "
            "print(spm_msgs.__file__); print(len(s.serialize_message(SystemSnapshot())))")
    run_env = {**env, "PYTHONPATH": str(site),
               "LD_LIBRARY_PATH": os.pathsep.join(
                   filter(None, [str(install / "lib"), os.environ.get("LD_LIBRARY_PATH")])),
               "AMENT_PREFIX_PATH": f"{install}{os.pathsep}{VENV}"}
    out = subprocess.run([sys.executable, "-c", code], env=run_env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert str(install) in out.stdout.splitlines()[0]
