"""Figure strips (simulations.evaluate.figure_strip, used by eval; the demo's strips share its
panels): Alice's target is marked in I_d, and a run done at I^0 has no blank I^1 panel."""

from __future__ import annotations

import numpy as np

from simulations.evaluate import figure_strip, mark_target, strip_of
from simulations.user import UserRun

W = 320


def _img(value: int) -> np.ndarray:
    return np.full((360, 640, 3), value, np.uint8)


def _panel(strip: np.ndarray, k: int) -> np.ndarray:
    return strip[:, k * (W + 4): k * (W + 4) + W]


def test_a_run_done_at_step_0_shows_no_blank_panel_and_the_target_is_marked() -> None:
    run = UserRun(outcome="success", first_overlay=(_img(120), None), images={"I0": _img(100), "Im": _img(140)})
    strip = figure_strip(run, _img(90), width=W)
    assert strip.shape[1] == 4 * W + 3 * 4  # I^0, I^0 + interface, I^m, I_d: no I^1 panel
    for k in range(4):
        assert _panel(strip, k)[:180].max() > 40  # no dark placeholder among them
    d = _panel(strip, 3)[:180]  # I_d scaled to 320 x 180: the target (its centre) is circled in red
    red = (d[..., 2] > 200) & (d[..., 0] < 60) & (d[..., 1] < 60)
    ys, xs = np.nonzero(red)
    assert red.sum() > 50 and abs(xs.mean() - W / 2) < 8 and abs(ys.mean() - 90) < 8


def test_a_run_with_a_second_view_has_five_panels_and_any_target_pixel_is_marked() -> None:
    run = UserRun(outcome="success", first_overlay=(_img(120), None), second_overlay=(_img(130), None),
                  images={"I0": _img(100), "I1": _img(130), "Im": _img(140)})
    strip = figure_strip(run, _img(90), width=W, target=(160.0, 90.0))
    assert strip.shape[1] == 5 * W + 4 * 4
    d = _panel(strip, 4)[:180]
    ys, xs = np.nonzero((d[..., 2] > 200) & (d[..., 1] < 60))
    assert abs(xs.mean() - 80) < 8 and abs(ys.mean() - 45) < 8  # (160, 90) of 640 x 360, at half scale
    assert mark_target(_img(90), (10.0, 10.0)).shape == (360, 640, 3)
    assert strip_of([(None, "missing")], W).shape[1] == W
