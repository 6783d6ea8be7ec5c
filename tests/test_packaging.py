"""The package as a user installs it: a wheel built from this tree, installed into a fresh
virtual environment, run from a directory outside the repository. It must carry everything it
needs (the UR5e model, the simulated rigs' calibrations), install `ecd` as its entry point and
no top-level `cli` module, and run `ecd robot check` and `ecd deploy --sim --policy scripted`."""

import json
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(command: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {"PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl", "HOME": str(cwd)}
    result = subprocess.run(
        command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert result.returncode == 0, f"{command}\n{result.stdout}\n{result.stderr}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """(the fresh environment's bin/, a working directory outside the repository)."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"  # built from a copy: setuptools writes build/ into its source
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    shutil.copytree(
        ROOT / "ecd_robot", source / "ecd_robot", ignore=shutil.ignore_patterns("__pycache__")
    )
    # No build isolation: the build backend is requirements.lock's setuptools (nothing is
    # downloaded); a fresh venv's own setuptools 65 cannot build wheels without `wheel`.
    wheels = tmp / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--disable-pip-version-check",
          "--no-deps", "--no-build-isolation", "-w", str(wheels), str(source)], tmp)  # fmt: skip
    (wheel,) = wheels.glob("ecd_robot-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], tmp)
    # The dependencies come from this environment (no downloads); the package from the wheel.
    # addsitedir runs this environment's .pth files, its editable finder included: that finder
    # comes after the path entries, so the wheel's copy of ecd_robot is the one imported.
    deps = sysconfig.get_paths()["purelib"]
    (site,) = (venv / "lib").glob("python3*/site-packages")
    (site / "ecd_dependencies.pth").write_text(f"import site; site.addsitedir({deps!r})\n")
    _run([str(venv / "bin" / "pip"), "install", "--quiet", "--disable-pip-version-check",
          "--no-deps", str(wheel)], tmp)  # fmt: skip
    work = tmp / "elsewhere"
    work.mkdir()
    return venv / "bin", work


def test_the_wheel_imports_its_own_copy_and_no_top_level_cli(installed):
    bin_dir, work = installed
    probe = (
        "import importlib.util, json, ecd_robot;"
        "from ecd_robot.robot.ur5e_description import MJCF_PATH;"
        "print(json.dumps({'package': ecd_robot.__file__, 'model': str(MJCF_PATH),"
        " 'model_exists': MJCF_PATH.exists(),"
        " 'cli': importlib.util.find_spec('cli') is not None}))"
    )
    found = json.loads(_run([str(bin_dir / "python"), "-c", probe], work).stdout)
    venv = str(bin_dir.parent)
    assert found["package"].startswith(venv), found  # not the checkout's
    assert found["model"].startswith(venv) and found["model_exists"], found
    assert not found["cli"], "a top-level module named cli was installed"


def test_the_installed_ecd_checks_the_robot_and_deploys_the_scripted_policy(installed):
    bin_dir, work = installed
    check = _run([str(bin_dir / "ecd"), "robot", "check", "--samples", "50",
                  "--ik-targets", "5"], work)  # fmt: skip
    assert "robot check passed" in check.stdout
    deployed = _run([str(bin_dir / "ecd"), "deploy", "--sim", "--task", "push-v3",
                     "--policy", "scripted", "--no-record",
                     "--json", "push.json"], work)  # fmt: skip
    record = json.loads((work / "push.json").read_text())
    # The shipped calibration of the table rig was found outside the checkout.
    assert record["summary"]["ur5e_sim_success"] == 1.0, deployed.stdout
