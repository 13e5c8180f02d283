"""Meshcat in a real browser: headless Chromium (Debian's ``chromium`` + ``chromium-driver``)
driven by Selenium opens the live page and finds the forklift and the tuning sliders (labels
not cut); the tune page looks at truck and pallet, shows the plan's T and J and re-plans
when a slider is moved in the browser, and saves a config that loads back; during a
simulated run the page's readout shows the time, phase and target; the saved HTML replay
holds the recording, its overlay readout follows the animation's time, the target and the
contact are marked. Skipped, with the reason, when Chromium, its driver or Selenium is
missing (CI installs them)."""

from __future__ import annotations

import re
import shutil
import time

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
if CHROMIUM is None or DRIVER is None:
    pytest.skip("headless Chromium not installed (apt-get install chromium chromium-driver)",
                allow_module_level=True)
webdriver = pytest.importorskip(
    "selenium.webdriver", reason="selenium not installed (pip install -e '.[dev]')")

from selenium.webdriver.chrome.options import Options  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402


@pytest.fixture(scope="module")
def browser():
    opts = Options()
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
              "--enable-unsafe-swiftshader", "--window-size=1200,800"):
        opts.add_argument(a)
    opts.binary_location = CHROMIUM
    drv = webdriver.Chrome(options=opts, service=Service(DRIVER))
    yield drv
    drv.quit()


def _wait_for(drv, script: str, timeout: float = 20.0):
    t0 = time.monotonic()
    while True:
        try:
            val = drv.execute_script(script)
        except Exception:  # noqa: BLE001 -- the page is still loading
            val = None
        if val:
            return val
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for: {script}")
        time.sleep(0.25)


def _open_controls(drv) -> None:
    """Open Meshcat's control panel (it starts closed)."""
    _wait_for(drv, "return document.querySelector('.dg.main .close-button')")
    drv.execute_script("const b = document.querySelector('.dg.main .close-button');"
                       "if (b.textContent.includes('Open')) b.click();")


# the labels of the panel's own rows (the added controls, not Meshcat's scene folders) that
# do not fit on one line (cut: the row hides the rest)
CUT_LABELS = """
return [...document.querySelectorAll('.dg.main > ul > li.cr .property-name')]
  .filter(e => e.offsetParent !== null && e.textContent.trim())
  .filter(e => { const r = document.createRange(); r.selectNodeContents(e);
                 return r.getClientRects().length > 1 ||
                        r.getBoundingClientRect().width > e.clientWidth + 0.5; })
  .map(e => e.textContent);
"""
PANEL_TEXT = ("return [...document.querySelectorAll('.dg.main .property-name')]"
              ".map(e => e.textContent).join('\\n')")


FORKLIFT = ("return (typeof viewer !== 'undefined') && viewer.scene_tree.find(['forklift']) "
            "? Object.keys(viewer.scene_tree.find(['forklift']).children) : null")


def test_live_page_shows_forklift_and_tuning_sliders(browser):
    from pydrake.geometry import Meshcat

    from models.vehicle import load_vehicle
    from sim.cli.tune import (
        BUTTONS,
        GAIN_SLIDERS,
        SLIDERS,
        VEHICLE_SLIDERS,
        add_tuning_controls,
    )
    from sim.closed_loop.config import ControllerConfig
    from sim.closed_loop.laser import default_X_VL
    from sim.closed_loop.visualizer import draw_forklift

    meshcat = Meshcat()
    spec = load_vehicle("reference-forklift")
    draw_forklift(meshcat, spec, default_X_VL(spec))
    add_tuning_controls(meshcat, ControllerConfig(),
                        {"tau": 0.12, "B": 9.6, "C": 1.3, "mu": 0.8})
    browser.get(meshcat.web_url())
    parts = _wait_for(browser, FORKLIFT)
    assert {"body", "forks", "wheels", "mast", "laser"} <= set(parts)
    text = _wait_for(browser, "return document.body.innerText.includes('tire mu') && "
                              "document.body.innerText")
    for name, *_ in SLIDERS + GAIN_SLIDERS + VEHICLE_SLIDERS:
        assert name in text
    for b in BUTTONS:
        assert b in text
    assert meshcat.GetSliderValue("knots N") == pytest.approx(30)
    assert meshcat.GetSliderValue("insert k_lat") == pytest.approx(8.0)
    _open_controls(browser)
    assert _wait_for(browser, "return document.querySelector('.dg.main .property-name')"
                              ".offsetParent !== null")
    assert browser.execute_script(CUT_LABELS) == []
    # a click in the browser reaches Python (what 'tune' polls)
    clicked = browser.execute_script(
        "const e = [...document.querySelectorAll('.property-name')]"
        ".find(x => x.textContent.trim() === arguments[0]);"
        "if (!e) return null; const li = e.closest('li') || e.parentElement; li.click();"
        "return li.tagName;", "Re-run")
    assert clicked
    t0 = time.monotonic()
    while meshcat.GetButtonClicks("Re-run") < 1 and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert meshcat.GetButtonClicks("Re-run") == 1


# where a world point (x, y, z) lands in the view: normalized device coordinates of the
# page's camera (inside the picture: |x|, |y| < 1, z < 1)
PROJECT = """
const cam = viewer.camera; cam.updateMatrixWorld(true);
return arguments[0].map(p => { const v = cam.position.clone().set(p[0], p[1], p[2]);
                               v.project(cam); return [v.x, v.y, v.z]; });
"""
PLAN_T = r"plan: T ([0-9.]+) s, s ([0-9.]+) m"
# the text texture on show of the camera-fixed HUD ``arguments[0]`` (null before one is
# decoded); the HUD's node must be a child of the page's camera (fixed in the view)
HUD_SRC = """
const root = viewer.scene_tree.find(['Cameras', 'default', 'rotated', '<object>', 'rlpf']);
if (root.object.parent !== viewer.camera) return 'not in the camera';
const n = root.children[arguments[0]];
if (!n) return null;
for (const k of ['a', 'b']) {
  const c = n.children[k];
  if (c && c.object.visible && c.children['<object>']) {
    const o = c.children['<object>'].object;
    const m = o.material || (o.children[0] || {}).material;
    const img = m && m.emissiveMap && m.emissiveMap.image;
    return img && img.width > 0 ? img.src : null;
  }
}
return null;
"""


def _hud(name: str, other_than: str | None = None) -> str:
    """A script returning the HUD ``name``'s texture on show (other than ``other_than``)."""
    body = HUD_SRC.replace("arguments[0]", repr(name))
    cond = f" && s !== {other_than!r}" if other_than else ""
    return f"const s = (() => {{{body}}})(); return s && s.startsWith('data:'){cond} && s"


def _click_slider(drv, name: str, fraction: float) -> None:
    """Click the slider ``name`` at ``fraction`` of its bar (as a user sets it)."""
    from selenium.webdriver.common.action_chains import ActionChains

    bar = drv.execute_script(
        "const e = [...document.querySelectorAll('.dg.main .property-name')]"
        ".find(x => x.textContent === arguments[0]);"
        "return e.closest('li').querySelector('.slider');", name)
    w = bar.size["width"]
    ActionChains(drv).move_to_element_with_offset(bar, int((fraction - 0.5) * w), 0) \
        .click().perform()


def _click_button(drv, name: str) -> None:
    drv.execute_script(
        "const e = [...document.querySelectorAll('.dg.main .property-name')]"
        ".find(x => x.textContent === arguments[0]); e.closest('li').click();", name)


def _poll_until(page, drv, script: str, timeout: float = 60.0):
    """Run the tune page's rounds until ``script`` returns something truthy."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        assert page.poll()
        val = drv.execute_script(script)
        if val:
            return val
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for: {script}")


def test_tune_page_view_plan_feedback_slider_and_save(browser, tmp_path):
    from pydrake.geometry import Meshcat

    from models.vehicle import load_vehicle
    from sim.cli.tune import TunePage
    from sim.closed_loop.config import ControllerConfig, load_config
    from sim.closed_loop.laser import default_X_VL
    from sim.closed_loop.scenario import DEFAULT_SCENARIO, from_catalogue

    base = load_vehicle("reference-forklift")
    sc = from_catalogue(DEFAULT_SCENARIO, 0, base, default_X_VL(base))
    vehicle = {"tau": base.tau_delta, "B": base.tires.B, "C": base.tires.C, "mu": base.tires.mu}
    meshcat = Meshcat()
    out = tmp_path / "tuned.yaml"
    page = TunePage(meshcat, sc, base, ControllerConfig(), vehicle, out=str(out),
                    scenario_name=DEFAULT_SCENARIO)
    assert page.poll()  # the first plan
    browser.get(meshcat.web_url())
    _wait_for(browser, FORKLIFT)
    _open_controls(browser)
    has_plan = f"const t = ({PANEL_TEXT.removeprefix('return ')}); " \
               f"return /{PLAN_T}/.test(t) && t"
    text = _wait_for(browser, has_plan)
    T0 = float(re.search(PLAN_T, text).group(1))
    assert T0 == pytest.approx(page.last and float(re.search(PLAN_T, page.plan_lines[0])[1]))
    assert re.search(r"J [0-9.]+, \w+ \(\d+ ms\)", text)
    assert browser.execute_script(CUT_LABELS) == []
    # the first view: truck and target pallet both in the picture
    X_WP = sc.scene.pallets[sc.target].X_WP
    ndc = browser.execute_script(PROJECT, [[sc.X_WV0.x, sc.X_WV0.y, 0.5],
                                           [X_WP.x, X_WP.y, 0.1]])
    for x, y, z in ndc:
        assert abs(x) < 0.9 and abs(y) < 0.9 and z < 1.0, ndc
    fk = browser.execute_script(
        "const v = viewer.scene_tree.find(['forklift']).object.position; return [v.x, v.y];")
    assert fk == pytest.approx([sc.X_WV0.x, sc.X_WV0.y], abs=1e-6)
    assert _wait_for(browser, "return viewer.scene_tree.find(['target']).children.pin && 1")
    hud0 = _poll_until(page, browser, _hud("tune"))  # the plan at the bottom of the view
    assert hud0.startswith("data:image/png")
    # a slider moved in the browser: a new plan, its T in the page
    _click_slider(browser, "w_T (1/s)", 0.8)
    new_T = f"const t = ({PANEL_TEXT.removeprefix('return ')}); const m = t.match(/{PLAN_T}/);" \
            f" return m && Math.abs(parseFloat(m[1]) - {T0}) > 0.005 && m[1]"
    T1 = float(_poll_until(page, browser, new_T))
    w = meshcat.GetSliderValue("w_T (1/s)")
    assert w > 2.0 and T1 != T0
    assert page.plan_lines[0].startswith(f"plan: T {T1:.2f} s")
    hud1 = _poll_until(page, browser, _hud("tune", hud0))
    assert hud1.startswith("data:image/png")  # the view's text followed the new plan
    # "Save config" in the page: a commented, rounded YAML the typed loader reads back
    _click_button(browser, "Save config")
    _poll_until(page, browser, f"return ({PANEL_TEXT.removeprefix('return ')})"
                               ".includes('saved tuned.yaml')")
    text = out.read_text()
    assert "w_time:" in text and "# 1/s" in text and "# 1/m^2" in text
    assert not re.search(r"\d\.\d*(0000000|9999999)\d", text), text
    cfg = load_config(out)
    assert cfg.controller.w_time == pytest.approx(w, abs=1e-9)
    assert cfg.vehicle_overrides.B == pytest.approx(vehicle["B"])


SEEK = "viewer.animator.seek(arguments[0]); viewer.animator.time = arguments[0];"
OVERLAY = "return document.getElementById('rlpf-readout').textContent"
LAMP = ("return Object.fromEntries(Object.entries(viewer.scene_tree.find(['forklift', "
        "'phase']).children).map(([k, c]) => [k, c.object.visible]))")
PLANS_SHOWN = ("return Object.values(viewer.scene_tree.find(['plan']).children)"
               ".filter(c => c.object.visible).length")


def _shot(drv, name: str) -> None:
    """A screenshot into $RLPF_SCREENSHOTS (when set: for reviews, not asserted on)."""
    import os

    d = os.environ.get("RLPF_SCREENSHOTS")
    if d:
        drv.save_screenshot(os.path.join(d, name))


@pytest.mark.slow
def test_simulate_readout_live_and_replay_overlay(browser, tmp_path):
    from pydrake.geometry import Meshcat

    from models.vehicle import load_vehicle
    from sim.closed_loop.config import ControllerConfig, RunConfig
    from sim.closed_loop.controller import PHASES
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop
    from sim.closed_loop.scenario import random_docking_scenario

    meshcat = Meshcat()
    spec = load_vehicle("reference-forklift")
    sc = random_docking_scenario(5, spec, distance=(2.5, 2.5), lateral=0.1, yaw_deg=3.0,
                                 prior_pos=0.15, prior_yaw_deg=3.0, clutter=False)
    loop = build_closed_loop(sc, ControllerConfig(), RunConfig(seed=5), meshcat=meshcat)
    browser.get(meshcat.web_url())
    _wait_for(browser, FORKLIFT)
    _open_controls(browser)
    X_WP = sc.scene.pallets[sc.target].X_WP  # the first view holds truck and target pallet
    for x, y, z in browser.execute_script(PROJECT, [[sc.X_WV0.x, sc.X_WV0.y, 0.5],
                                                    [X_WP.x, X_WP.y, 0.1]]):
        assert abs(x) < 0.9 and abs(y) < 0.9 and z < 1.0
    seen = {}

    def watch(t: float, t_end: float) -> None:  # the page's readout at sim time >= 2 s,
        # taken while the simulation waits (on this test's thread, the progress callback:
        # Meshcat refuses calls from others; a watcher thread raced the end of the run)
        if t < 2.0 or seen:
            return
        try:
            seen["live"] = _wait_for(
                browser, f"const t = ({PANEL_TEXT.removeprefix('return ')}); "
                         r"return /t +[1-9][0-9.]* s \| phase: [a-z]+/.test(t) && t")
            seen["hud"] = _wait_for(browser, _hud("readout"))
            _shot(browser, "simulate_live.png")
        except AssertionError as e:
            seen["error"] = str(e)

    res = run_closed_loop(loop, timeout=6.0, progress=watch)  # a few seconds are enough
    assert "live" in seen, seen
    live = seen["live"]
    t_live, phase_live = re.search(r"t +([0-9.]+) s \| phase: ([a-z]+)", live).groups()
    assert float(t_live) < res.sim_time - 2.0  # the page during the run, not after it
    rows = loop.visualizer.timeline  # (t, lines) of the readout, as the replay has them
    assert [x for x in live.split("\n") if x.startswith("t ")][0] in \
        [lines[0] for _, lines in rows]  # the page showed the run's state of that moment
    assert phase_live in {str(p) for p in PHASES}
    assert "target: pallet 0 (epal-800), green pin" in live and "contact: none" in live
    assert re.search(r"plan #\d+: T [0-9.]+ s \([0-9.]+ left\), J [0-9.]+", live), live
    assert re.search(r"error: lat [+-]\d+\.\d mm, head [+-]\d+\.\d\d deg", live), live
    assert browser.execute_script(CUT_LABELS) == []
    final = _wait_for(  # (the page's last update may arrive after a readout of the same
        # phase: wait for the one of the run's end, as loaded machines showed)
        browser, f"const t = ({PANEL_TEXT.removeprefix('return ')}); "
                 f"const m = /t +([0-9.]+) s \\|/.exec(t); "
                 f"return t.includes('phase: {res.controller.phase}') && m && "
                 f"parseFloat(m[1]) >= {res.sim_time - 0.06:.3f} && t")
    t_end = float(re.search(r"t +([0-9.]+) s \|", final)[1])
    assert t_end == pytest.approx(res.sim_time, abs=0.06)
    assert set(_wait_for(browser, "return Object.keys(viewer.scene_tree.find(['target'])"
                                  ".children)")) >= {"halo", "pin", "pole"}
    # the same lines fixed in the view (a texture that changed as the run went on)
    assert seen["hud"].startswith("data:image/png")
    hud_end = _wait_for(browser, _hud("readout", seen["hud"]))
    assert hud_end.startswith("data:image/png")
    # the replay: the recording, and the readout overlay at the animation's time
    html = loop.visualizer.save_html(tmp_path / "replay.html")
    assert "set_animation" in html.read_text()
    browser.get(html.as_uri())
    parts = _wait_for(browser, FORKLIFT)
    assert "forks" in parts and "phase" in parts
    duration = _wait_for(browser, "return viewer.animator.duration")
    assert duration == pytest.approx(res.sim_time, abs=0.2)
    assert browser.execute_script(  # the overlay, not the live HUD's last text
        "return viewer.scene_tree.find(['Cameras', 'default', 'rotated', '<object>', "
        "'rlpf']).object.visible") is False
    n_plans = _wait_for(browser, "return viewer.scene_tree.find(['plan']) && "
                                 "Object.keys(viewer.scene_tree.find(['plan']).children).length")
    assert n_plans >= 2
    # moments over the run (each phase's first row among them): the overlay shows that
    # moment's readout, the lamp and sign over the mast that moment's phase
    firsts = {}
    for k, (_, lines) in enumerate(rows):
        firsts.setdefault(re.search(r"phase: ([a-z]+)", lines[0])[1], k)
    picks = sorted(set(firsts.values()) | {len(rows) // 3, len(rows) // 2})
    browser.execute_script("viewer.animator.pause();")
    for k in picks:
        t_k, lines_k = rows[k]
        browser.execute_script(SEEK, t_k + 0.01)
        at = _wait_for(browser, "const e = document.getElementById('rlpf-readout'); "
                                f"return e.dataset.time === '{t_k:.2f}' && e.textContent")
        assert at.split("\n") == lines_k
        assert "target: pallet 0 (epal-800)" in at
        phase_k = re.search(r"phase: ([a-z]+)", lines_k[0])[1]
        assert {p for p, v in browser.execute_script(LAMP).items() if v} == {phase_k}, t_k
        if k == len(rows) // 2:
            assert browser.execute_script(PLANS_SHOWN) == 1  # the plan of the moment only
            _shot(browser, "replay_mid.png")
    # the signs' text textures arrived (phase names over the mast, TARGET over the pallet)
    for path in (["target", "sign"], ["forklift", "phase", phase_k, "sign"]):
        assert _wait_for(browser, f"const o = viewer.scene_tree.find({path + ['<object>']})"
                                  ".object; const m = o.material || (o.children[0] || {})"
                                  ".material; const x = m && m.emissiveMap; "
                                  "return x && x.image && x.image.width > 0")
    browser.execute_script(SEEK, duration)
    end = _wait_for(browser, f"const t = document.getElementById('rlpf-readout').textContent;"
                             f" return t.includes('phase: {res.controller.phase}') && t")
    assert "contact: none" in end
    assert {k for k, v in browser.execute_script(LAMP).items() if v} == \
        {str(res.controller.phase)}


def test_contact_marked_live_and_from_its_time_in_the_replay(browser, tmp_path):
    from pydrake.geometry import Meshcat

    from models.vehicle import load_vehicle
    from sim.closed_loop.laser import default_X_VL
    from sim.closed_loop.scenario import random_docking_scenario
    from sim.closed_loop.visualizer import X3, MeshcatVisualizer

    meshcat = Meshcat()
    spec = load_vehicle("reference-forklift")
    sc = random_docking_scenario(5, spec, distance=(2.5, 2.5), lateral=0.1, yaw_deg=3.0,
                                 prior_pos=0.15, prior_yaw_deg=3.0, clutter=False)
    viz = MeshcatVisualizer(meshcat, sc.scene, spec, default_X_VL(spec), sc.target)
    viz.start_recording()
    meshcat.SetTransform("/forklift", X3(sc.X_WV0), time_in_recording=0.0)
    viz.mark_contact({"time": 1.5, "kind": "collision", "part": "fork_left",
                      "object": "drum:0", "where": [1.0, 0.5]})
    viz.finish_recording()
    browser.get(meshcat.web_url())
    _open_controls(browser)
    line = "CONTACT at 1.50 s: fork_left"
    assert _wait_for(browser, f"return ({PANEL_TEXT.removeprefix('return ')})"
                              f".includes('{line}')")
    html = viz.save_html(tmp_path / "contact.html")
    browser.get(html.as_uri())
    _wait_for(browser, "return viewer.animator.duration > 1.4")
    shown = "return viewer.scene_tree.find(['contact']).object.visible"
    browser.execute_script("viewer.animator.pause();" + SEEK, 0.5)
    assert browser.execute_script(shown) is False
    browser.execute_script(SEEK, 1.5)
    assert browser.execute_script(shown) is True
    overlay = _wait_for(browser, OVERLAY)
    assert line in overlay and "into drum:0" in overlay
    assert set(browser.execute_script(
        "return Object.keys(viewer.scene_tree.find(['contact']).children)")) >= {"ball", "pole"}
    # a fork in another pallet is named so
    viz.reset_drawing(sc.scene, sc.target, default_X_VL(spec))
    viz.mark_contact({"time": 2.0, "kind": "wrong_pallet", "part": "fork_right",
                      "object": "pallet:1:block_left", "where": [1.0, -0.5]})
    assert viz._readout.lines[-2:] == ["WRONG PALLET at 2.00 s: fork_right",
                                       "  into pallet:1:block_left"]
    assert _wait_for(browser, "return true") and meshcat.HasPath("/contact/ball")
