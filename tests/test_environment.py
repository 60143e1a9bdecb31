"""The same environment everywhere (issue 28, part 5): requirements.lock pins every dependency of
pyproject.toml (all extras) to one version, made by uv with the command the README gives to
refresh it; the README's two commands install from it; summary.json names the numerical
packages' versions."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def _lock() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-]+)==([^\s;]+)", line)
        if m:
            pins[canonicalize_name(m.group(1))] = m.group(2)
    return pins


def test_the_lock_pins_every_dependency_and_extra() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in project["optional-dependencies"].values():
        reqs += [Requirement(r) for r in extra]
    pins = _lock()
    for r in reqs:
        name = canonicalize_name(r.name)
        assert name in pins, f"{r.name} is not in requirements.lock: refresh it (README, 'The lock file')"
        assert r.specifier.contains(pins[name], prereleases=True), (str(r), pins[name])
    assert pins["mypy"].split(".")[:2] != ["2", "5"]  # mypy 2.5.0: 9 errors in core (numpy stubs)


def test_the_readme_commands_install_from_the_lock_and_say_how_to_refresh_it() -> None:
    readme = (ROOT / "README.md").read_text()
    for marker in ("<!-- main-command -->", "<!-- test-command -->"):
        assert "-c requirements.lock" in readme.split(marker, 1)[1].split("```")[1]
    header = (ROOT / "requirements.lock").read_text().splitlines()[1].strip("# ").strip()
    assert header.startswith("uv pip compile pyproject.toml")
    refresh = " ".join(readme.split("**The lock file.**", 1)[1].split("```")[1].replace("\\\n", " ").split())
    assert header in refresh, (header, refresh)


def test_summary_names_the_numerical_packages_versions() -> None:
    from importlib import metadata

    from fitorobot_nav.app.versions import numerical_versions

    v = numerical_versions()
    assert v["numpy"] == metadata.version("numpy") and v["scipy"] == metadata.version("scipy")
    assert set(v) >= {"numpy", "scipy", "cvxpy", "clarabel", "osqp", "opencv-python-headless"}
