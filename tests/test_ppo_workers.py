"""PPO rollouts collected in worker processes (``PPOConfig(rollout_workers=k)``).

Checked against the simulator itself (the recorded transitions replayed in one process) and
against the policy (the recorded values and log-probabilities recomputed), and the training
built on them: deterministic, learning, and equal to the in-process statistics.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch

from course_lib.algos import ppo
from course_lib.algos.ppo_workers import RolloutWorkers


def _net(seed=0):
    torch.manual_seed(seed)
    return ppo.ActorCritic(3, 1, (16, 16), log_std_init=0.0)


def test_a_workers_rollout_is_what_the_simulator_and_the_policy_give():
    """Replaying every recorded action in fresh environments (same seeds, same resets) gives the
    recorded observations, rewards and ends; the recorded values and log-probabilities are the
    network's; at an episode's end the bootstrap value is that of its final observation."""
    torch.set_num_threads(1)
    n, T, seed = 5, 230, 11  # 230 steps: every pendulum episode (200 steps) is truncated once
    net = _net()
    mean, var = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.6, 2.0])
    w = RolloutWorkers("Pendulum-v1", n, 2, seed, (16, 16))
    try:
        first = w.initial_obs.copy()
        data, finished = w.rollout(net, (mean, var), T, update=0)
    finally:
        w.close()
    assert data["obs"].shape == (T, n, 3) and data["act"].shape == (T, n, 1)
    norm = lambda o: np.clip((o - mean) / np.sqrt(var + 1e-8), -10, 10).astype(np.float32)  # noqa: E731
    envs = [gym.make("Pendulum-v1") for _ in range(n)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    np.testing.assert_array_equal(obs, first)
    ends = []
    for t in range(T):
        np.testing.assert_array_equal(data["obs"][t], norm(obs))
        for i, e in enumerate(envs):
            o, r, term, trunc, _ = e.step(np.clip(data["act"][t, i], -2, 2))
            assert r == data["rew"][t, i] and term == data["term"][t, i] and trunc == data["trunc"][t, i]
            with torch.no_grad():  # the bootstrap value: V of the episode's own last observation
                assert torch.isclose(net.value(torch.as_tensor(norm(o)[None]))[0],
                                     torch.tensor(data["next_val"][t, i]), atol=1e-6)
            if term or trunc:
                ends.append((t, i))
                o, _ = e.reset()
            np.testing.assert_array_equal(o, data["raw_next_obs"][t, i])
            obs[i] = o
    assert ends == [(t, i) for t, i, _ret, _len in finished] and len(ends) == n
    assert all(length == 200 for *_, length in finished)
    with torch.no_grad():
        x, a = torch.as_tensor(data["obs"]), torch.as_tensor(data["act"])
        np.testing.assert_allclose(net.value(x).numpy(), data["val"], atol=1e-6)
        np.testing.assert_allclose(net.log_prob(x, a).numpy(), data["log_prob"], atol=1e-5)


def test_training_with_rollout_workers_is_deterministic_and_learns():
    torch.set_num_threads(1)
    cfg = dict(env_id="Pendulum-v1", n_envs=8, n_steps=128, total_steps=40_960, batch_size=256,
               lr=2e-3, n_epochs=10, gamma=0.95, lam=0.95, seed=3, anneal_lr=True, rollout_workers=2)
    a1, h1 = ppo.train(ppo.PPOConfig(**cfg), progress=False)
    a2, h2 = ppo.train(ppo.PPOConfig(**cfg), progress=False)
    assert h1["all_returns"] == h2["all_returns"] and h1["value_loss"] == h2["value_loss"]
    for p, q in zip(a1.net.parameters(), a2.net.parameters()):
        assert torch.equal(p, q)
    # the observation statistics saw every observation once, as in the in-process loop
    n_obs = 8 + cfg["total_steps"]  # the first observations, then one per env step
    assert a1.obs_norm.rms.count == pytest.approx(1e-4 + n_obs)
    first, last = np.mean(h1["all_returns"][:8]), np.mean(h1["all_returns"][-8:])  # one per env
    assert last > first + 500, (first, last)
    # other worker counts draw other exploration noise: another (equally valid) run
    _, h3 = ppo.train(ppo.PPOConfig(**{**cfg, "rollout_workers": 1}), progress=False)
    assert h3["all_returns"] != h1["all_returns"]


@pytest.mark.parametrize("k", [0, 9, True, 1.5])
def test_rollout_workers_must_be_a_count_of_processes(k):
    with pytest.raises(ValueError, match="rollout_workers"):
        ppo.PPOConfig(env_id="Pendulum-v1", n_envs=8, n_steps=16, batch_size=16, rollout_workers=k)


def test_rollout_workers_and_async_envs_exclude_each_other():
    with pytest.raises(ValueError, match="choose one"):
        ppo.PPOConfig(env_id="Pendulum-v1", n_envs=8, n_steps=16, batch_size=16, rollout_workers=2,
                      async_envs=True)


# ---- overlap_rollouts: the next rollout collected while the learner updates -----------------

_PENDULUM = dict(env_id="Pendulum-v1", n_envs=8, n_steps=128, total_steps=40_960, batch_size=256,
                 lr=2e-3, n_epochs=10, gamma=0.95, lam=0.95, seed=3, anneal_lr=True, rollout_workers=2)


def _lag_probe(cfg):
    """Train ``cfg`` with an update function that, at the first minibatch of every update, keeps
    the weights the learner starts the update from and the log-probabilities it is given."""
    per_update = cfg["n_epochs"] * cfg["n_envs"] * cfg["n_steps"] // cfg["batch_size"]
    calls, starts, batches = [0], [], []

    def update_fn(net, optim, obs, act, logp, *args, **kwargs):
        if calls[0] % per_update == 0:
            starts.append({k: v.detach().clone() for k, v in net.state_dict().items()})
            batches.append((obs.clone(), act.clone(), logp.clone()))
        calls[0] += 1
        return ppo.ppo_minibatch_update(net, optim, obs, act, logp, *args, **kwargs)

    ppo.train(ppo.PPOConfig(**cfg), progress=False, update_fn=update_fn)
    net = ppo.ActorCritic(3, 1, ppo.PPOConfig(**cfg).hidden)

    def logp_under(state, batch):
        net.load_state_dict(state)
        with torch.no_grad():
            return net.log_prob(batch[0], batch[1]).numpy()

    return starts, batches, logp_under


def test_overlapped_rollouts_come_from_the_policy_one_update_earlier():
    """Without overlap every update's data were collected by the weights it starts from (ratio
    1 at the first minibatch); with overlap, update k's data come from the weights update k - 1
    started from (one update of lag), and the update is given those log-probabilities."""
    torch.set_num_threads(1)
    cfg = {**_PENDULUM, "total_steps": 4 * 8 * 128}
    starts, batches, logp_under = _lag_probe(cfg)
    assert len(starts) == 4
    for k in range(4):
        np.testing.assert_allclose(logp_under(starts[k], batches[k]), batches[k][2].numpy(), atol=1e-5)
    starts, batches, logp_under = _lag_probe({**cfg, "overlap_rollouts": True})
    np.testing.assert_allclose(logp_under(starts[0], batches[0]), batches[0][2].numpy(), atol=1e-5)
    for k in range(1, 4):
        np.testing.assert_allclose(logp_under(starts[k - 1], batches[k]), batches[k][2].numpy(), atol=1e-5)
        gap = np.abs(logp_under(starts[k], batches[k]) - batches[k][2].numpy()).max()
        assert gap > 1e-3, f"update {k}: the data look collected by the current weights ({gap})"


def test_training_with_overlapped_rollouts_is_deterministic_and_learns():
    torch.set_num_threads(1)
    # 80 updates, not 40: the lag slows learning down (40 updates reach about -900 from -1250
    # with the overlap and about -220 without; 80 updates about -340 and -250)
    cfg = {**_PENDULUM, "overlap_rollouts": True, "total_steps": 81_920}
    a1, h1 = ppo.train(ppo.PPOConfig(**cfg), progress=False)
    a2, h2 = ppo.train(ppo.PPOConfig(**cfg), progress=False)
    assert h1["all_returns"] == h2["all_returns"] and h1["value_loss"] == h2["value_loss"]
    for p, q in zip(a1.net.parameters(), a2.net.parameters()):
        assert torch.equal(p, q)
    n_obs = 8 + cfg["total_steps"]  # every observation taken in once, none twice
    assert a1.obs_norm.rms.count == pytest.approx(1e-4 + n_obs)
    assert len(h1["steps"]) == cfg["total_steps"] // (8 * 128)
    first, last = np.mean(h1["all_returns"][:8]), np.mean(h1["all_returns"][-8:])
    assert last > first + 500, (first, last)


def test_a_run_stopped_during_an_overlapped_rollout_shuts_its_workers_down_cleanly(monkeypatch):
    """An error in the callback while the next rollout is in flight: the workers still take
    "close" and exit by themselves (exit code 0), rather than being terminated."""
    import course_lib.algos.ppo_workers as pw

    torch.set_num_threads(1)
    seen = []

    class Stop(Exception):
        pass

    def stop(history, agent):
        assert seen == [] and len(history["steps"]) == 1
        raise Stop("the student pressed stop")

    class Spied(pw.RolloutWorkers):  # train() imports the class when it runs: it gets this one
        def close(self):
            if not self.closed:
                seen.append((self, self.pending))
            super().close()

    monkeypatch.setattr(pw, "RolloutWorkers", Spied)
    with pytest.raises(Stop):
        ppo.train(ppo.PPOConfig(**{**_PENDULUM, "overlap_rollouts": True}), progress=False, callback=stop)
    ((w, pending),) = seen
    assert pending, "the next rollout was in flight when the run stopped"
    assert w.closed and not w.pending
    assert [p.exitcode for p in w._procs] == [0, 0]


def test_rollout_workers_start_and_finish_must_alternate():
    w = RolloutWorkers("Pendulum-v1", 4, 2, 0, (16, 16))
    try:
        with pytest.raises(RuntimeError, match="no rollout was started"):
            w.finish()
        w.start(_net(), None, 8, update=0)
        with pytest.raises(RuntimeError, match="not finished"):
            w.start(_net(), None, 8, update=1)
        data, _ = w.finish()
        assert data["obs"].shape == (8, 4, 3)
    finally:
        w.close()


@pytest.mark.parametrize("bad, match", [(dict(overlap_rollouts=True), "needs rollout_workers"),
                                        (dict(overlap_rollouts=1, rollout_workers=2), "True or False")])
def test_overlap_rollouts_needs_workers_and_a_boolean(bad, match):
    with pytest.raises(ValueError, match=match):
        ppo.PPOConfig(env_id="Pendulum-v1", n_envs=8, n_steps=16, batch_size=16, **bad)
