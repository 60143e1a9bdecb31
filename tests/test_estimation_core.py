"""The estimation room (issue 28): one Kalman core under the fused and the slip filter, the fused
filter's sensor registry, and the registry of localisers and slip sources."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fitorobot_nav.core.estimation import registry
from fitorobot_nav.core.estimation.fused import FusedFilter, FusedParams
from fitorobot_nav.core.estimation.fused_sensors import FUSED_LAYOUT, FUSED_SENSORS, FUSED_SOURCES, SAMPLED_SOURCES
from fitorobot_nav.core.estimation.interfaces import SENSOR_INPUTS
from fitorobot_nav.core.estimation.kalman import Consider, Gate, GatedKalman, Measurement, StateLayout, considered
from fitorobot_nav.core.estimation.slip_filter import SLIP_LAYOUT, SlipFilter, SlipFilterParams, TrackRates
from fitorobot_nav.core.models import RobotParams
from fitorobot_nav.nodes.localiser_node import LOCALIZATION_METHODS, LocaliserNodeParams

ROOT = Path(__file__).resolve().parents[1]


def test_layouts_name_every_state_once() -> None:
    assert FUSED_LAYOUT.n == 15 and SLIP_LAYOUT.n == 4
    assert FUSED_LAYOUT.indices("x", "theta_k", "b_k") == (0, 13, 14)
    with pytest.raises(ValueError):
        StateLayout(("a", "a"))
    with pytest.raises(ValueError):
        StateLayout(("a",), angles=("b",))


def test_both_filters_are_instances_of_the_core() -> None:
    f = FusedFilter(FusedParams(), SlipFilterParams(), 0.5, 0.15, 0.6)
    s = SlipFilter(SlipFilterParams())
    assert isinstance(f.kf, GatedKalman) and isinstance(s.kf, GatedKalman)
    assert f.kf.x.shape == (FUSED_LAYOUT.n,) and s.x.shape == (SLIP_LAYOUT.n,)


def test_consider_rules() -> None:
    rules = (Consider((0,), all_of=frozenset({"a", "b"})), Consider((1, 2), any_of=frozenset({"c", "d"})))
    assert considered(rules, {"a", "b", "c"}) == []
    assert considered(rules, {"a", "d"}) == [0]
    assert considered(rules, set()) == [0, 1, 2]


def test_gate_rejects_then_recovers_with_a_reset() -> None:
    """A scalar model far outside its gate is rejected recover - 1 times, then taken as a change:
    the reset states forget (their variance set) and the measurement is used."""
    kf = GatedKalman(np.zeros(4), np.eye(4) * 1e-4, Gate(lambda dof: 16.0, 3, (0, 1), 1.0))
    # v(x) = 1 - (i_r + i_l) / 2 = 1 predicted, 0.5 read: 35 sigma
    m = Measurement(np.array([0.5]), TrackRates("radar_speed", 1.0, 1.0, 0.5, 1e-4))
    kf_x0 = kf.x.copy()
    for _ in range(2):
        res = kf.update_all([m], [])
        assert res.rejected == ("radar_speed",) and res.used == ()
    np.testing.assert_array_equal(kf.x, kf_x0)
    res = kf.update_all([m], [])
    assert res.used == ("radar_speed",) and kf.resets == 1 and kf.counts == {"gate_radar_speed": 2}
    # after the reset P = diag(1, 1, 1e-4, 1e-4), H = (-1/2, -1/2, 0, 0): x_j = 0.5 * 0.5 / 0.5001 in closed form
    np.testing.assert_allclose(kf.x, [0.25 / 0.5001, 0.25 / 0.5001, 0.0, 0.0], rtol=1e-12, atol=1e-15)


def test_the_sensor_registry_covers_the_sources() -> None:
    assert {s.source for s in FUSED_SENSORS} == set(FUSED_SOURCES)
    assert set(SAMPLED_SOURCES) <= set(FUSED_SOURCES)
    assert len({s.kind for s in FUSED_SENSORS}) == len(FUSED_SENSORS)


@pytest.mark.parametrize("method", LOCALIZATION_METHODS)
def test_every_localiser_builds_with_each_slip_source_it_allows(method: str) -> None:
    assert tuple(registry.LOCALISERS) == LOCALIZATION_METHODS
    for source in ("auto", *registry.SLIP_SOURCES):
        params = LocaliserNodeParams(method=method, slip_source=source)
        if source == "vision" and not registry.LOCALISERS[method].vision:
            with pytest.raises(ValueError, match="vision"):
                registry.build(params, RobotParams(), source)
            continue
        loc, slip = registry.build(params, RobotParams(), source)
        assert loc.inputs | slip.inputs <= set(SENSOR_INPUTS)
        assert slip.from_localiser == (registry.resolve_slip_source(source, method) == "vision")


def test_node_params_extend_the_core_params_field_for_field() -> None:
    core = [f.name for f in dataclasses.fields(registry.LocaliserParams)]
    node = [f.name for f in dataclasses.fields(LocaliserNodeParams)]
    assert node[:len(core)] == core and node[len(core):] == ["odom_topic", "slip_topic", "diagnostics_topic"]


def test_estimation_imports_neither_control_nor_sim() -> None:
    """The order inside core: planning, models, estimation, control, sim."""
    bad = []
    for path in (ROOT / "fitorobot_nav" / "core" / "estimation").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"{path.name}: {n}" for n in names
                    if n.startswith(("fitorobot_nav.core.control", "fitorobot_nav.core.sim"))]
    for spec in (*registry.LOCALISERS.values(), *registry.SLIP_SOURCES.values()):
        assert spec.factory.startswith("fitorobot_nav.core.estimation.")
        registry._load(spec.factory)  # every registry string resolves
    assert bad == []
