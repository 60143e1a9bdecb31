"""scipy's ``linprog`` (HiGHS), imported on first use.

scipy.optimize costs about 0.3 s of start-up, and a run whose offline designs are cached
never solves an LP (the book profile's LP weights (4.10) do, and pay the import then)."""

from __future__ import annotations

from typing import Any


def linprog(*args: Any, **kwargs: Any) -> Any:
    from scipy.optimize import linprog as _scipy_linprog

    return _scipy_linprog(*args, **kwargs)
