"""Where a bag may be written, checked before a run starts (``--record``)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from fitorobot_nav.bags.mcap_format import part_path
from fitorobot_nav.params import ConfigError

#: a bag needs this much free space where it is written before the run starts [bytes] (the
#: default run's bag is about 4 MB per 6 s with the cameras: 64 MB is some minutes of it)
MIN_FREE_BYTES = 64 * 1024 * 1024


def check_record_path(record: Path | str, out: Path | str | None = None, overwrite: bool = False) -> Path:
    """The absolute bag path, or ConfigError (one line) if it cannot take a new recording:
    a directory, inside or equal to the output folder (replaced as a whole at the end), an
    existing bag (unless ``overwrite``), or a folder that cannot be written."""
    path = Path(record).absolute()
    if path.is_dir():
        raise ConfigError(f"--record {record}: is a directory; give a file name such as {path / 'run.mcap'}")
    if out is not None:
        o = Path(out).absolute()
        if path == o or o in path.parents:
            raise ConfigError(f"--record {record}: is inside the output folder --out {out}, which the run "
                              "replaces as a whole; record beside it")
    if path.exists() and not overwrite:
        raise ConfigError(f"--record {record}: a file exists there; pass --overwrite to replace it")
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        # a real probe: os.access says yes for root on read-only mounts and for /proc
        with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{path.name}.probe-"):
            pass
    except OSError as exc:
        raise ConfigError(f"--record {record}: cannot write in {parent} ({exc.strerror or exc})") from None
    try:
        free = shutil.disk_usage(parent).free
    except OSError:
        free = None
    if free is not None and free < MIN_FREE_BYTES:
        raise ConfigError(f"--record {record}: only {free / 1e6:.1f} MB free in {parent} "
                          f"(at least {MIN_FREE_BYTES / 1e6:.0f} MB needed)")
    stale = part_path(path)
    if stale.is_dir():
        raise ConfigError(f"--record {record}: {stale} (the temporary name) is a directory")
    return path

