"""`python -m fitorobot_nav` is the `fitorobot-nav` command."""

import gc
import sys

try:
    from fitorobot_nav.cli import main
except KeyboardInterrupt:  # Ctrl-C in the first tens of ms, before the command's own handler
    exec("pass")  # clears CPython's "unhandled" mark (see cli._main), so the status is 130
    print("fitorobot-nav: interrupted: nothing written", file=sys.stderr)
    raise SystemExit(130) from None

status = main()
if not any(m in sys.modules for m in ("fitorobot_nav.runtime.dds", "fitorobot_nav.runtime.rclpy_backend", "rclpy")):
    # Everything the command wrote is closed by now. The interpreter's last collection at exit
    # walks every object of a run (about 80 ms, 3 % of the default command); frozen, they are
    # freed by reference counting as the modules are torn down. Not after DDS or rclpy: their
    # participants are left to the collector to delete, so that peers see them leave.
    gc.freeze()
raise SystemExit(status)
