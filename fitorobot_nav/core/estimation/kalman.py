"""One Kalman core for every filter of the estimation room (issue 28): a state layout, the
measurement-model protocol, and the gated sequential Joseph update written once.

After OpenVINS' ``ov_msckf`` (a StateHelper that owns (x, P) and does the EKF update for any
measurement Jacobian, plus one small updater per sensor) and robot_localization (each sensor
declares which states it observes): a filter here is a :class:`StateLayout`, a few
:class:`MeasurementModel` classes (``h(x) -> (h, H, R)``), the :class:`Consider` rules saying
which states a window's evidence observes, and a :class:`GatedKalman` doing the rest -- the
Mahalanobis gate, the recovery after a run of rejections, the Schmidt consider states and the
Joseph-form update. The fused localiser (14 states) and the slip filter (4 states) are two
instances of it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StateLayout:
    """The names of a filter's states, in order; ``angles`` those that are headings (wrapped)."""

    names: tuple[str, ...]
    angles: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if len(set(self.names)) != len(self.names) or not set(self.angles) <= set(self.names):
            raise ValueError(f"state names must be distinct and include the angles: {self.names}, {self.angles}")

    @property
    def n(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def indices(self, *names: str) -> tuple[int, ...]:
        return tuple(self.names.index(k) for k in names)


class MeasurementModel(Protocol):
    """One sensor's measurement: its kind (the gate's and the counters' name), whether its
    innovation is an angle (wrapped to (-pi, pi]), and ``h(x) -> (h(x), H = dh/dx, R)``."""

    @property
    def kind(self) -> str: ...
    @property
    def angular(self) -> bool: ...

    def h(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]: ...


@dataclass(frozen=True)
class Measurement:
    """A value z of a model, to be gated and used in one window."""

    z: FloatArray
    model: MeasurementModel

    @property
    def kind(self) -> str:
        return self.model.kind


@dataclass(frozen=True)
class Consider:
    """States updated only in a window whose evidence (the kinds used, plus conditions such as
    ``standing``) includes every name of ``all_of`` and, if given, one of ``any_of``; otherwise
    they are Schmidt consider states: their gain is zero, their uncertainty carried."""

    states: tuple[int, ...]
    all_of: frozenset[str] = frozenset()
    any_of: frozenset[str] = frozenset()

    def observed(self, evidence: frozenset[str]) -> bool:
        return self.all_of <= evidence and (not self.any_of or bool(self.any_of & evidence))


def considered(rules: Iterable[Consider], evidence: Iterable[str]) -> list[int]:
    """The consider states of a window with this evidence."""
    ev = frozenset(evidence)
    return [i for r in rules if not r.observed(ev) for i in r.states]


def wrap(a: FloatArray) -> FloatArray:
    # (a + pi) mod 2 pi - pi rather than core.models.wrap_angle's arctan2 form: they differ in the
    # last bit, which a closed-loop run amplifies to a millimetre of the figures quoted in docs
    return np.asarray((np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi, dtype=float)


def walk_covariance(common_walk: float, difference_walk: float) -> FloatArray:
    """The 2x2 covariance rate of (i_r, i_l) from independent walks of their mean and their
    difference: i_r = c + d / 2, i_l = c - d / 2."""
    qc, qd = common_walk ** 2, 0.25 * difference_walk ** 2
    return np.array([[qc + qd, qc - qd], [qc - qd, qc + qd]])


class LinearGaussian:
    """The Kalman filter's algebra on (x, P), shared by every model: predict with a Jacobian
    and process noise, update with a measurement's Jacobian and noise (Joseph form, exact for a
    linear-Gaussian model; tests check it against a closed form)."""

    scalar_form = False  # see :meth:`update`

    def __init__(self, x: FloatArray, P: FloatArray) -> None:
        self.x = np.array(x, dtype=float)
        self.P = np.array(P, dtype=float)

    def predict(self, x_new: FloatArray, F: FloatArray, Q: FloatArray) -> None:
        self.x = x_new
        self.P = F @ self.P @ F.T + Q

    def predict_rows(self, x_new: FloatArray, rows: Sequence[int], F_rows: FloatArray, Q: FloatArray) -> None:
        """:meth:`predict` for an F that is the identity but for ``rows`` (given as F_rows): the
        same P, in two (rows x n x n) products instead of two n^3 ones (the 50 Hz step)."""
        r = list(rows)
        A = self.P.copy()
        A[r, :] = F_rows @ self.P
        P = A.copy()
        P[:, r] = A @ F_rows.T
        self.x = x_new
        self.P = P + Q

    def innovation(self, z: FloatArray, h: FloatArray, H: FloatArray, R: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        """Innovation, its covariance and its squared Mahalanobis distance."""
        nu = np.atleast_1d(z - h)
        S = H @ self.P @ H.T + R
        return nu, S, float(nu @ np.linalg.solve(S, nu))

    def update(self, nu: FloatArray, S: FloatArray, H: FloatArray, R: FloatArray,
               frozen: Sequence[int] = ()) -> None:
        """x += K nu, P = (I - K H) P (I - K H)^T + K R K^T; the rows of K for ``frozen``
        (Schmidt consider states) are zero, so the Joseph form keeps P the true error covariance."""
        if self.scalar_form and nu.size == 1:
            # a scalar measurement as the slip filter has always done it: k = P h / s, no solve,
            # no re-symmetrisation (the same algebra; kept so that its runs stay bit-identical)
            h, r = H[0], float(R[0, 0])
            ph = self.P @ h
            k = ph / (float(h @ ph) + r)
            if frozen:
                k[list(frozen)] = 0.0
            self.x = self.x + k * float(nu[0])
            a = np.eye(self.x.size) - np.outer(k, h)
            self.P = a @ self.P @ a.T + r * np.outer(k, k)
            return
        K = np.linalg.solve(S, H @ self.P).T
        if frozen:
            K[list(frozen), :] = 0.0
        self.x = self.x + K @ nu
        A = np.eye(self.x.size) - K @ H
        self.P = A @ self.P @ A.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)

    def relax(self, states: Sequence[int], target: FloatArray, decay: FloatArray, variance: FloatArray) -> None:
        """A first-order Gauss-Markov step of ``states`` about ``target`` in the coordinates
        (common, difference) = T x of a track pair: x <- m + M (x - m) with M = T^-1 diag(decay) T,
        P <- D P D^T, and the process noise T^-1 diag((1 - decay^2) variance) T^-T added."""
        i = list(states)
        M = _T_INV @ np.diag(decay) @ _T
        self.x[i] = target + M @ (self.x[i] - target)
        D = np.eye(self.x.size)
        D[np.ix_(i, i)] = M
        self.P = D @ self.P @ D.T
        q = np.diag((1.0 - np.asarray(decay) ** 2) * np.asarray(variance))
        self.P[np.ix_(i, i)] += _T_INV @ q @ _T_INV.T

    def clamp(self, states: Sequence[int], limit: float) -> None:
        for i in states:
            self.x[i] = min(limit, max(-limit, self.x[i]))

    def clone(self, dst: Sequence[int], src: Sequence[int]) -> None:
        """Stochastic cloning: ``dst`` become copies of ``src`` (values, and the covariance rows
        and columns, so that the block becomes P[src, src], fully correlated with the source)."""
        x, P = self.x, self.P
        x[list(dst)] = x[list(src)]
        P[list(dst), :] = P[list(src), :]  # rows, then columns
        P[:, list(dst)] = P[:, list(src)]

    def reset_block(self, states: Sequence[int], variance: float) -> None:
        """Forget what is known of ``states``: their rows and columns zeroed, their variance set."""
        i = list(states)
        self.P[i, :] = 0.0
        self.P[:, i] = 0.0
        for k in i:
            self.P[k, k] = variance


_T = np.array([[0.5, 0.5], [1.0, -1.0]])  # (i_r, i_l) -> (common, difference)
_T_INV = np.array([[1.0, 0.5], [1.0, -0.5]])


@dataclass(frozen=True)
class Gate:
    """The Mahalanobis gate and its recovery: a measurement is rejected when its squared
    distance exceeds ``threshold(dof)``; after ``recover`` consecutive rejections of one kind
    it is taken as a change, not an outlier: ``reset_states`` forget what they knew (variance
    ``reset_variance``) and the measurement is used (no lock-out)."""

    threshold: Callable[[int], float]
    recover: int
    reset_states: tuple[int, ...]
    reset_variance: float
    reject_key: str = "gate_{}"  # the counter of a rejection, formatted with its kind


@dataclass(frozen=True)
class UpdateResult:
    used: tuple[str, ...]
    rejected: tuple[str, ...]
    nis: tuple[tuple[str, float, int], ...]  # (kind, squared Mahalanobis distance, dof)


@dataclass
class AdaptiveNoise:
    """Innovation-driven adaptive R for one measurement kind (covariance matching, Mehra 1972;
    Mohamed and Schwarz 1999): over the last ``frames`` measurements (an exponential window) the
    innovations' mean square per component, less the prediction's part H P H^T, against the
    model's R gives a factor lambda >= 1 on that component's variance, applied to the next
    measurement. A sensor whose errors outgrow its model for a while (the VO over a shadow's edge)
    is then weighted down and its covariance grown to what its innovations show, and a model that
    holds keeps lambda near 1. Each squared innovation is clipped at ``clip`` times its predicted
    variance (a single outlier, gated anyway, must not inflate the next ``frames``); the factor is
    capped at ``max_factor``."""

    frames: int
    clip: float = 25.0
    max_factor: float = 100.0
    _nu2: FloatArray | None = None
    _hph: FloatArray | None = None
    _r: FloatArray | None = None
    _n: int = 0

    def factor(self, size: int) -> FloatArray:
        """lambda per component (ones before any measurement, or of another size)."""
        if self._nu2 is None or self._hph is None or self._r is None or self._nu2.size != size:
            return np.ones(size)
        lam = (self._nu2 - self._hph) / np.maximum(self._r, 1e-300)
        return np.asarray(np.clip(lam, 1.0, self.max_factor), dtype=float)

    def observe(self, nu: FloatArray, hph: FloatArray, r: FloatArray) -> None:
        """One measurement's innovation, its prediction part diag(H P H^T) and its model R's diagonal."""
        nu2 = np.minimum(np.asarray(nu, dtype=float) ** 2, self.clip * (hph + r))
        if self._nu2 is None or self._hph is None or self._r is None or self._nu2.size != nu2.size:
            self._nu2, self._hph, self._r, self._n = nu2, np.array(hph, dtype=float), np.array(r, dtype=float), 1
            return
        self._n += 1
        a = 1.0 / min(self._n, self.frames)  # the plain mean until the window fills
        self._nu2 = self._nu2 + a * (nu2 - self._nu2)
        self._hph = self._hph + a * (hph - self._hph)
        self._r = self._r + a * (r - self._r)


@dataclass
class GatedKalman(LinearGaussian):
    """(x, P) with a gate: :meth:`update_all` takes a window's measurements in order, each gated,
    recovered after a run of rejections, and used in a Joseph update with the window's
    consider states."""

    x: FloatArray
    P: FloatArray
    gate: Gate
    counts: dict[str, int] = field(default_factory=dict)  # rejections by reason, cumulative
    resets: int = 0
    scalar_form: bool = False
    adaptive: dict[str, AdaptiveNoise] = field(default_factory=dict)  # by measurement kind
    _run: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.x = np.array(self.x, dtype=float)
        self.P = np.array(self.P, dtype=float)

    def count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def reset(self) -> None:
        self.reset_block(self.gate.reset_states, self.gate.reset_variance)
        self.resets += 1

    def measure(self, m: Measurement, observe: bool = False) -> tuple[FloatArray, FloatArray, float, FloatArray, FloatArray]:
        """(innovation, its covariance, squared Mahalanobis distance, H, R) of ``m`` now; a kind
        with an :class:`AdaptiveNoise` has its R scaled by the factor of the measurements before
        it (and, with ``observe``, this innovation is then added to them against the model's R)."""
        h, H, R = m.model.h(self.x)
        ad = self.adaptive.get(m.kind)
        if ad is not None:
            d = np.sqrt(ad.factor(R.shape[0]))
            if observe:
                nu0 = np.atleast_1d(m.z - h)
                ad.observe(wrap(nu0) if m.model.angular else nu0, np.einsum("ij,jk,ik->i", H, self.P, H), np.diag(R).copy())
            R = R * np.outer(d, d)
        nu, S, d2 = self.innovation(m.z, h, H, R)
        if m.model.angular:
            nu = np.atleast_1d(wrap(nu))
            d2 = float(nu @ np.linalg.solve(S, nu))
        return nu, S, d2, H, R

    def update_all(self, measurements: Sequence[Measurement], frozen: Sequence[int],
                   corroborated: frozenset[str] = frozenset()) -> UpdateResult:
        """Each measurement in turn. A kind in ``corroborated`` (another sensor agrees with it,
        not with the prediction) is used at once after the reset, without a rejection."""
        g = self.gate
        used: list[str] = []
        rejected: list[str] = []
        nis: list[tuple[str, float, int]] = []
        for m in measurements:
            kind = m.kind
            nu, S, d2, H, R = self.measure(m, observe=True)
            if d2 > g.threshold(nu.size):
                run = self._run.get(kind, 0) + 1
                self._run[kind] = run
                if kind in corroborated:
                    self.count("turn_change_accepted")
                elif run < g.recover:
                    rejected.append(kind)
                    self.count(g.reject_key.format(kind))
                    continue
                self.reset()
                nu, S, d2, H, R = self.measure(m)
            self._run[kind] = 0
            nis.append((kind, d2, nu.size))
            self.update(nu, S, H, R, frozen)
            used.append(kind)
        return UpdateResult(tuple(used), tuple(rejected), tuple(nis))
