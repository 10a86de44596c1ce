"""The shipped agents of Exercise 5-2's experiment still reach their recorded rates, and the
lecture-05 plotting helpers work on them."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from course_lib.pretrained import RECIPES  # noqa: E402
from course_lib.pretrained import maddpg_position_control as exp  # noqa: E402
from course_lib.viz import marl as viz  # noqa: E402


@pytest.fixture(scope="module")
def shipped():
    return exp.load()


def test_recipe_is_registered_and_record_is_complete():
    assert "maddpg-position-control" in RECIPES
    rec = exp.record()
    for key in ("command", "seeds", "steps_per_training", "wall_time_s", "machine", "date", "results",
                "eval_episodes", "curves"):
        assert key in rec, key
    assert rec["command"].startswith("rlcourse train maddpg-position-control")
    assert set(rec["results"]) == set(exp.CODES) | set(exp.BASELINES) and rec["codes"] == exp.CODES


def test_shipped_agents_reach_recorded_rates_and_the_lectures_findings(shipped):
    rec = exp.record()["results"]
    means = {}
    for code, runs in shipped.items():
        kw = exp.CODES[code] if code in exp.CODES else exp.BASELINES[code][0]
        assert len(runs) == 3 and runs[0].env_kwargs == kw
        ev = [exp.evaluate_agents(a, a.env_kwargs) for a in runs]
        s, c = [e["success_rate"] for e in ev], [e["collision_rate"] for e in ev]
        np.testing.assert_allclose(s, rec[code]["success"], atol=0.011)   # evaluation is deterministic
        np.testing.assert_allclose(c, rec[code]["collision"], atol=0.011)
        means[code] = (np.mean(s), np.mean(c))
    assert means["Code 3"][0] >= 0.95 and means["Code 3"][1] <= 0.05      # issue 6's target
    assert means["Code 2"][1] > means["Code 3"][1] + 0.05                   # the lecture's finding
    assert means["Code 1"][1] > 0.5                                         # no penalty: collides
    base = means["Code 3, independent DDPG"]
    assert means["Code 3"][0] > base[0] + 0.3          # centralized critics learn it, independent ones not
    assert shipped["Code 3, independent DDPG"][0].config.centralized is False


def test_recorded_curves_are_histories():
    (h, *_) = exp.record_histories("Code 3")
    assert set(h) == set(exp.CURVE_KEYS)
    assert np.all(np.diff(h["env_steps"]) > 0) and h["env_steps"][-1] <= exp.CONFIG["total_steps"]
    with pytest.raises(KeyError, match="Code 9"):
        exp.record_histories("Code 9")


def test_smooth_history_is_a_trailing_mean():
    h = {"return": np.array([1.0, 3.0, 5.0, 7.0]), "other": np.arange(4)}
    s = viz.smooth_history(h, window=2)
    np.testing.assert_allclose(s["return"], [1.0, 2.0, 4.0, 6.0])
    assert s["other"] is h["other"]


def test_plots_and_rollouts(shipped):
    agents = shipped["Code 3"][0]
    r = viz.rollout_positions(agents, agents.env_kwargs, seed=10_000)
    assert r["positions"].shape == (51, 2, 2) and r["goals"].shape == (2, 2)
    assert r["info"]["success"] in (True, False)
    figs = [viz.plot_ctde(), viz.plot_trajectories({"a": r, "b": r}),
            viz.plot_rates({"Code 3": {"success": [1.0, 0.9], "collision": [0.0, 0.1]}})]
    frames = viz.frames_side_by_side([r, r])
    assert len(frames) == 51 and frames[0].shape == (240, 486, 3)
    for f in figs:
        plt.close(f)
