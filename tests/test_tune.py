"""``rlpf-dock tune`` without a browser: the sliders' values (with the float noise of their
steps) saved as a commented YAML of rounded values that the typed config loader reads back;
the plan feedback lines of a plan and of a failed one."""

from __future__ import annotations

import re

import pytest


@pytest.fixture(scope="module")
def base():
    from models.vehicle import load_vehicle

    return load_vehicle("reference-forklift")


def _page(base, out):
    from pydrake.geometry import Meshcat

    from sim.cli.tune import TunePage
    from sim.closed_loop.config import ControllerConfig
    from sim.closed_loop.laser import default_X_VL
    from sim.closed_loop.scenario import DEFAULT_SCENARIO, from_catalogue

    sc = from_catalogue(DEFAULT_SCENARIO, 0, base, default_X_VL(base))
    vehicle = {"tau": base.tau_delta, "B": base.tires.B, "C": base.tires.C, "mu": base.tires.mu}
    return TunePage(Meshcat(), sc, base, ControllerConfig(), vehicle, out=str(out),
                    scenario_name=DEFAULT_SCENARIO)


def test_saved_config_is_commented_rounded_and_loads_back(base, tmp_path):
    from sim.cli.tune import read_controls
    from sim.closed_loop.config import load_config

    out = tmp_path / "tuned.yaml"
    page = _page(base, out)
    m = page.meshcat
    m.SetSliderValue("w_T (1/s)", 0.15)
    m.SetSliderValue("tire B (1/rad)", 9.6)
    m.SetSliderValue("insert k_head", 7.3)
    c, ov = read_controls(m, page.cfg)
    # the sliders' steps leave float noise (k * step): what the file must not carry
    assert repr(c.w_time) != "0.15" or repr(ov["B"]) != "9.6"
    page.save(c, ov)
    text = out.read_text()
    assert not re.search(r"\d\.\d*(0000000|9999999)\d", text), text
    assert re.search(r"^  w_time: 0\.15  # 1/s", text, re.M), text
    assert re.search(r"^  insert_k_head: 7\.3  # 1/m", text, re.M), text
    assert re.search(r"^  B: 9\.6$", text, re.M), text
    assert "# saved by rlpf-dock tune --scenario single-pallet-angled --seed 0" in text
    keyed = [ln for ln in text.splitlines() if re.match(r"^  \w+: ", ln)]
    assert sum("#" in ln for ln in keyed) >= 0.9 * len(keyed)  # (nearly) every key explained
    cfg = load_config(out)
    assert cfg.controller.w_time == 0.15 and cfg.controller.insert_k_head == 7.3
    assert cfg.controller.knots == c.knots and isinstance(cfg.controller.knots, int)
    assert cfg.vehicle_overrides.B == 9.6
    for k, v in vars(c).items():
        assert getattr(cfg.controller, k) == (pytest.approx(v, rel=1e-6)
                                              if isinstance(v, float) else v), k
    assert page.save_line == "saved tuned.yaml"
    # a second save of the same page overwrites its own file; another page does not
    page.save(c, ov)
    assert page.save_line == "saved tuned.yaml"
    other = _page(base, out)
    other.save(c, ov)
    assert other.save_line.startswith("not saved") and "tuned.yaml" in other.save_line


def test_plan_feedback_lines():
    from types import SimpleNamespace

    from sim.cli.tune import plan_feedback

    plan = SimpleNamespace(T=8.4213, distance=5.126, cost={"J": 2.31549})
    ok = plan_feedback(SimpleNamespace(ok=True, plan=plan, status="success", reason="",
                                       solve_time=0.1234))
    assert ok == ["plan: T 8.42 s, s 5.13 m", "J 2.315, success (123 ms)"]
    bad = plan_feedback(SimpleNamespace(ok=False, plan=None, status="infeasible",
                                        reason="end pose unreachable", solve_time=0.5))
    assert bad == ["no plan (infeasible)", "end pose unreachable"]
