"""fitorobot_msgs and tf2_msgs for rclpy, built from our .msg definitions on first use.

rclpy needs a type support library per message type; Jazzy's PyPI wheels have none for our
``fitorobot_msgs`` and no ``tf2_msgs`` at all. The interface packages in
``fitorobot_msgs_py/ros2/`` (``ros2/fitorobot_msgs`` and ``ros2/tf2_msgs`` link there) are
built as colcon would build them, with CMake, ament_cmake and the rosidl generators of the
Python that runs rclpy (the ``ros2`` extra installs them from PyPI), into
``$FITOROBOT_NAV_CACHE/ros2_msgs/<key>``; the key hashes the sources and the interpreter, so a
changed .msg file or another venv builds afresh. A lock file serialises concurrent first
uses (the processes of one launch). Where the types import already (a sourced workspace
that built them), nothing is built.

The build is what ``colcon build`` does for an ament_cmake package (configure, build,
install); ``$ORIGIN`` run paths make the installed libraries find each other, and
:func:`add_to_path` puts the install on ``sys.path``, ``LD_LIBRARY_PATH`` (read by
the processes it starts), ``AMENT_PREFIX_PATH``, and loads its libraries (rosidl_typesupport_c
looks the Fast DDS type support up by file name).
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import importlib
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import fitorobot_msgs_py

#: our interface packages, in build order, and a type each that proves it imports
PACKAGES: tuple[tuple[str, str], ...] = (("tf2_msgs", "TFMessage"), ("fitorobot_msgs", "NodeStatus"))
SOURCES = Path(fitorobot_msgs_py.__file__).resolve().parent / "ros2"
MSG_DIR = Path(fitorobot_msgs_py.__file__).resolve().parent / "msg"


class MessageBuildError(RuntimeError):
    """The build of the interface packages failed (the log's tail is in the message)."""


def _cache_root() -> Path:
    # the same rule as app.launch.cache_dir (runtime sits below app and cannot import it)
    env = os.environ.get("FITOROBOT_NAV_CACHE")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "fitorobot-nav"
    return base / "ros2_msgs"


def source_files() -> list[Path]:
    return sorted(p for p in [*SOURCES.rglob("*"), *MSG_DIR.glob("*.msg")] if p.is_file())


def build_key() -> str:
    """Hash of every source file, the interpreter and its prefix (where rosidl comes from)."""
    h = hashlib.sha256()
    for p in source_files():
        h.update(str(p.relative_to(SOURCES.parent)).encode())
        h.update(p.read_bytes())
    h.update(f"{sys.executable}|{sys.prefix}|{sys.version}".encode())
    return h.hexdigest()[:16]


def site_packages(prefix: Path) -> Path:
    return prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"


def _prepend_env(name: str, value: str) -> None:
    parts = [p for p in os.environ.get(name, "").split(os.pathsep) if p]
    if value not in parts:
        os.environ[name] = os.pathsep.join([value, *parts])


def add_to_path(prefix: Path) -> None:
    """Make an install prefix's packages importable and its libraries findable (in this
    process and the ones it starts)."""
    sp = str(site_packages(prefix))
    if sp not in sys.path:
        sys.path.insert(0, sp)
    importlib.invalidate_caches()
    _prepend_env("LD_LIBRARY_PATH", str(prefix / "lib"))  # for the processes this one starts
    # rosidl_typesupport_c dlopen()s the Fast DDS type support by file name, searching the
    # LD_LIBRARY_PATH this process started with; a library already loaded under that name is
    # found first, so load ours now (their $ORIGIN run paths resolve their own dependencies)
    for lib in sorted((prefix / "lib").glob("lib*.so")):
        ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
    _prepend_env("AMENT_PREFIX_PATH", str(prefix))
    _prepend_env("PYTHONPATH", sp)


def _importable(pkg: str, name: str) -> bool:
    try:
        return hasattr(importlib.import_module(f"{pkg}.msg"), name)
    except ImportError:
        return False


def _run(cmd: list[str], log: Path, env: dict[str, str]) -> None:
    with log.open("a") as f:
        f.write("+ " + " ".join(cmd) + "\n")
        f.flush()
        rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if rc != 0:
        tail = "\n".join(log.read_text(errors="replace").splitlines()[-25:])
        raise MessageBuildError(f"building the ROS 2 messages failed ({cmd[0]} exit {rc}; log {log}):\n{tail}")


def build(prefix: Path, log: Path) -> None:
    """Configure, build and install each interface package into ``prefix`` (colcon's steps
    for ament_cmake, one package after the other; BUILD_TESTING off)."""
    if shutil.which("cmake") is None:
        raise MessageBuildError("building the ROS 2 messages needs cmake and a C/C++ compiler (not found)")
    env = dict(os.environ)
    # the interpreter's prefix holds ament_cmake and the rosidl generators (the ros2 extra);
    # a sourced Jazzy has them on AMENT_PREFIX_PATH / CMAKE_PREFIX_PATH already
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env[var] = os.pathsep.join(p for p in (str(prefix), env.get(var, ""), sys.prefix) if p)
    jobs = str(min(2, os.cpu_count() or 1))
    with tempfile.TemporaryDirectory(prefix="fitorobot-ros2-msgs-") as tmp:
        for pkg, _ in PACKAGES:
            bdir = Path(tmp) / pkg
            _run(["cmake", "-S", str(SOURCES / pkg), "-B", str(bdir), f"-DCMAKE_INSTALL_PREFIX={prefix}",
                  f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release",
                  "-DCMAKE_INSTALL_RPATH=$ORIGIN;$ORIGIN/../../..", "-Wno-dev"], log, env)
            _run(["cmake", "--build", str(bdir), "--target", "install", "--", f"-j{jobs}"], log, env)


def ensure_messages() -> Path | None:
    """The prefix that holds our interface packages for rclpy, built if need be; None when
    they import already (nothing to add)."""
    if all(_importable(pkg, name) for pkg, name in PACKAGES):
        return None
    root = _cache_root()
    prefix = root / build_key()
    root.mkdir(parents=True, exist_ok=True)
    with (root / ".lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one build at a time; the others wait, then find it done
        if not (prefix / ".complete").exists():
            if prefix.exists():
                shutil.rmtree(prefix)  # a build that died half-way
            prefix.mkdir(parents=True)
            log = root / f"{prefix.name}.log"  # kept beside the prefix when a build fails
            log.write_text("")
            print(f"[fitorobot-nav] building fitorobot_msgs and tf2_msgs for rclpy into {prefix} (first use)",
                  file=sys.stderr, flush=True)
            try:
                build(prefix, log)
            except BaseException:
                shutil.rmtree(prefix, ignore_errors=True)
                raise
            (prefix / ".complete").write_text(build_key() + "\n")
    add_to_path(prefix)
    for pkg, name in PACKAGES:
        if not _importable(pkg, name):
            raise MessageBuildError(f"{pkg}/msg/{name} built into {prefix} but does not import")
    return prefix
