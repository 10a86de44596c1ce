"""MADDPG / independent DDPG (lecture 05): update maths by hand, training, determinism, checkpoints,
and the generic PettingZoo path other lectures use."""

import functools

import numpy as np
import pytest
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from course_lib.algos import maddpg as M
from course_lib.envs.position_control import BatchedPositionControl, PositionControlEnv

N, OBS, ACT = 3, 4, 2


def np_mlp(net: M.AgentMLPs, i: int, x: np.ndarray, tanh_out: bool = False) -> np.ndarray:
    """Agent i's MLP evaluated by hand in numpy from its stacked weights (the one MLP if shared)."""
    i = 0 if net.shared else i
    Ws = [W.detach().double().numpy()[i] for W in net.weights]
    bs = [b.detach().double().numpy()[i, 0] for b in net.biases]
    for k, (W, b) in enumerate(zip(Ws, bs)):
        x = x @ W + b
        if k < len(Ws) - 1:
            x = np.maximum(x, 0.0)
    return np.tanh(x) if tanh_out else x


def random_batch(rng, B=16, p_term=0.3):
    return {"obs": rng.uniform(-1, 1, (B, N, OBS)).astype(np.float32),
            "action": rng.uniform(-1, 1, (B, N, ACT)).astype(np.float32),
            "reward": rng.normal(size=(B, N)).astype(np.float32),
            "next_obs": rng.uniform(-1, 1, (B, N, OBS)).astype(np.float32),
            "terminated": (rng.random(B) < p_term).astype(np.float32)}


def make_agents(centralized, seed=0, **cfg):
    torch.manual_seed(seed)
    agents = M.MADDPG(N, OBS, ACT, M.MADDPGConfig(centralized=centralized, hidden=(8, 8), **cfg))
    # make the targets differ from the online networks, as they do during training
    with torch.no_grad():
        for p in [*agents.actors_targ.parameters(), *agents.critics_targ.parameters()]:
            p.add_(0.1 * torch.randn_like(p))
    return agents


def critic_input_by_hand(s, a, i, centralized, own_first=False):
    """Q_i's input for one transition: [s_1..s_N, a_1..a_N] (MADDPG), [s_i, a_i] (independent), or
    agent i first, [s_i, s_-i, a_i, a_-i] (a critic shared by all agents)."""
    if not centralized:
        return np.concatenate([s[i], a[i]])
    order = [i, *(j for j in range(len(s)) if j != i)] if own_first else list(range(len(s)))
    return np.concatenate([s[order].reshape(-1), a[order].reshape(-1)])


# (centralized, shared_critic): MADDPG, independent DDPG, MADDPG with one critic for all agents
MODES = [(True, False), (False, False), (True, True)]


@pytest.mark.parametrize("centralized, shared_critic", MODES)
def test_critic_target_is_eq12_by_hand(centralized, shared_critic):
    rng = np.random.default_rng(1)
    agents, batch = make_agents(centralized, shared_critic=shared_critic), random_batch(rng)
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    y = M.critic_targets(t, agents.actors_targ, agents.critics_targ, 0.9, centralized,
                         shared_critic).numpy()
    assert y.shape == (N, 16)
    for b in range(16):
        s2 = batch["next_obs"][b].astype(float)
        a2 = np.stack([np_mlp(agents.actors_targ, j, s2[j], tanh_out=True) for j in range(N)])  # μ'_j(s'_j)
        for i in range(N):
            q = np_mlp(agents.critics_targ, i, critic_input_by_hand(s2, a2, i, centralized, shared_critic))[0]
            expected = batch["reward"][b, i] + 0.9 * (1 - batch["terminated"][b]) * q
            assert y[i, b] == pytest.approx(expected, abs=1e-5)


@pytest.mark.parametrize("centralized, shared_critic", MODES)
def test_critic_and_actor_losses_by_hand(centralized, shared_critic):
    rng = np.random.default_rng(2)
    agents, batch = make_agents(centralized, shared_critic=shared_critic), random_batch(rng)
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    y = torch.as_tensor(rng.normal(size=(N, 16)).astype(np.float32))
    loss_q = M.critic_loss(agents.critics, t, y, centralized, shared_critic).item()
    loss_mu = M.actor_losses(agents.actors, agents.critics, t, centralized, own_first=shared_critic).item()
    want_q = want_mu = 0.0
    for i in range(N):
        q = np.array([np_mlp(agents.critics, i, critic_input_by_hand(batch["obs"][b], batch["action"][b],
                                                                    i, centralized, shared_critic))[0]
                      for b in range(16)])
        want_q += np.mean((y[i].numpy() - q) ** 2)                         # eq. (18)
        q_mu = []
        for b in range(16):                                                # eq. (17): a_i = μ_i(s_i),
            a = batch["action"][b].astype(float).copy()                    # the others from the buffer
            a[i] = np_mlp(agents.actors, i, batch["obs"][b, i], tanh_out=True)
            x = critic_input_by_hand(batch["obs"][b], a, i, centralized, shared_critic)
            q_mu.append(np_mlp(agents.critics, i, x)[0])
        want_mu -= np.mean(q_mu)
    assert loss_q == pytest.approx(want_q, rel=1e-4)
    assert loss_mu == pytest.approx(want_mu, rel=1e-4, abs=1e-5)


def test_actor_gradient_of_agent_i_comes_only_from_critic_i():
    """∇_θi of the summed actor loss is ∇_θi of -Q_i alone: critic j ≠ i sees a_i from the buffer."""
    rng = np.random.default_rng(3)
    agents, batch = make_agents(True), random_batch(rng)
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    M.actor_losses(agents.actors, agents.critics, t, True).backward()
    g_all = agents.actors.weights[0].grad.clone()
    for i in range(N):
        agents.actors.zero_grad()
        mu = agents.actors(t["obs"].transpose(0, 1))[i]                    # μ_i(s_i), (B, act)
        a = t["action"].clone()
        a[:, i] = mu
        x = torch.cat([t["obs"].reshape(16, -1), a.reshape(16, -1)], dim=1)
        q_i = agents.critics(x.unsqueeze(0).expand(N, -1, -1))[i].squeeze(-1)
        (-q_i.mean()).backward()
        torch.testing.assert_close(agents.actors.weights[0].grad[i], g_all[i])


def test_update_soft_updates_targets_eq8_eq15():
    rng = np.random.default_rng(4)
    agents, batch = make_agents(True, tau=0.3), random_batch(rng)
    targets = [*agents.actors_targ.parameters(), *agents.critics_targ.parameters()]
    old_targ = [p.detach().clone() for p in targets]
    agents.update(batch)
    new_online = [p.detach() for p in [*agents.actors.parameters(), *agents.critics.parameters()]]
    new_targ = [p.detach() for p in [*agents.actors_targ.parameters(), *agents.critics_targ.parameters()]]
    for o, n, tg in zip(old_targ, new_online, new_targ):
        torch.testing.assert_close(tg, 0.3 * n + 0.7 * o)                 # θ' ← τθ + (1-τ)θ'


def test_agent_mlps_match_separate_networks():
    net = M.AgentMLPs(N, [OBS, 8, ACT])
    x = torch.randn(N, 5, OBS)
    out = net(x).detach().numpy()
    for i in range(N):
        np.testing.assert_allclose(out[i], np_mlp(net, i, x[i].double().numpy()), atol=1e-5)


def test_shared_actor_is_one_network_applied_to_every_agent():
    net = M.AgentMLPs(N, [OBS, 8, ACT], out_act=torch.tanh, shared=True)
    assert [tuple(W.shape) for W in net.weights] == [(1, OBS, 8), (1, 8, ACT)]
    x = torch.randn(N, 5, OBS)
    out = net(x).detach().numpy()
    for i in range(N):  # agent i's output is the one MLP (index 0) on agent i's input
        np.testing.assert_allclose(out[i], np_mlp(net, 0, x[i].double().numpy(), tanh_out=True), atol=1e-5)


def test_shared_actor_gradient_is_the_sum_of_every_agents_eq17_gradient():
    """With one actor for all, ∇_θ of the summed loss is Σ_i ∇_θ(-Q_i(s, .., μ_θ(s_i), ..)): every
    agent's experience trains the one network (checked against a loop over agents)."""
    rng = np.random.default_rng(5)
    agents, batch = make_agents(True, shared_actor=True), random_batch(rng)
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    M.actor_losses(agents.actors, agents.critics, t, True).backward()
    g_all = agents.actors.weights[0].grad.clone()
    total = torch.zeros_like(g_all)
    for i in range(N):
        agents.actors.zero_grad()
        mu = agents.actors(t["obs"].transpose(0, 1))[i]
        a = t["action"].clone()
        a[:, i] = mu
        x = torch.cat([t["obs"].reshape(16, -1), a.reshape(16, -1)], dim=1)
        (-agents.critics(x.unsqueeze(0).expand(N, -1, -1))[i].squeeze(-1).mean()).backward()
        total += agents.actors.weights[0].grad
    torch.testing.assert_close(g_all, total)
    same = np.tile(rng.uniform(-1, 1, (1, OBS)).astype(np.float32), (N, 1))
    acts = agents.act(same)
    assert np.all(acts == acts[0])  # identical observations, identical actions


def test_shared_critic_is_one_network_and_swapping_two_agents_swaps_their_q():
    """One critic, agent i's view first: relabelling agents k and k+1 leaves the order of the others
    unchanged for both of them, so it must swap Q_k and Q_k+1 exactly."""
    agents = make_agents(True, shared_critic=True)
    assert [tuple(W.shape)[0] for W in agents.critics.weights] == [1, 1, 1]
    assert agents.critics.sizes[0] == N * (OBS + ACT)
    rng = np.random.default_rng(9)
    t = {k: torch.as_tensor(v) for k, v in random_batch(rng).items()}
    q = agents.critics(M.critic_inputs(t["obs"], t["action"], True, own_first=True)).squeeze(-1)
    for k in range(N - 1):
        swap = list(range(N))
        swap[k], swap[k + 1] = k + 1, k
        q_sw = agents.critics(M.critic_inputs(t["obs"][:, swap], t["action"][:, swap], True,
                                              own_first=True)).squeeze(-1)
        torch.testing.assert_close(q_sw[[k, k + 1]], q[[k + 1, k]])
    plain = M.critic_inputs(t["obs"], t["action"], True)          # the usual MADDPG input is
    assert torch.equal(plain[0], plain[1])                        # the same for every critic
    assert not torch.equal(M.critic_inputs(t["obs"], t["action"], True, own_first=True)[1], plain[1])
    np.testing.assert_array_equal(M.own_first_order(3).numpy(), [[0, 1, 2], [1, 0, 2], [2, 0, 1]])


def test_shared_critic_trains_position_control():
    """The tiny instance of test_short_training_clearly_improves with one critic for both robots
    (each robot has its own goal and reward: agent i first tells the critic whose Q it computes)."""
    kw = dict(n_agents=2, collision_penalty=0.0, max_steps=25)
    cfg = tiny_config(shared_critic=True)
    torch.manual_seed(0)
    before = M.evaluate(M.MADDPG(2, 2, 2, cfg), BatchedPositionControl(50, **kw), 50)
    agents, _ = M.train(BatchedPositionControl(4, **kw), cfg, seed=0)
    after = M.evaluate(agents, BatchedPositionControl(50, **kw), 50)
    assert after["mean_goal_distance"] < 0.5 * before["mean_goal_distance"], (before, after)


def tiny_config(**kw):
    base = dict(total_steps=4000, n_envs=4, hidden=(32, 32), batch_size=64, learning_starts=500,
                gamma=0.9, updates_per_step=2)
    return M.MADDPGConfig(**{**base, **kw})


def test_augment_sees_every_sampled_batch_and_its_output_is_what_trains():
    env = functools.partial(BatchedPositionControl, 4, max_steps=15)
    cfg = tiny_config(total_steps=800, learning_starts=400)
    calls = []

    def identity(batch, rng):
        calls.append({k: v.shape for k, v in batch.items()})
        return batch

    plain, _ = M.train(env(), cfg, seed=2)
    same, _ = M.train(env(), cfg, seed=2, augment=identity)
    # one call per update: the joint steps at which 400, 404, ..., 800 transitions are stored,
    # two updates each
    assert len(calls) == ((800 - 400) // 4 + 1) * 2 and calls[0]["obs"] == (64, 2, 2)
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 2, 2)).astype(np.float32)
    np.testing.assert_array_equal(same.act(obs), plain.act(obs))  # an identity changes nothing

    def no_reward(batch, rng):  # the update must use what augment returns
        return {**batch, "reward": np.zeros_like(batch["reward"])}

    other, _ = M.train(env(), cfg, seed=2, augment=no_reward)
    assert not np.array_equal(other.act(obs), plain.act(obs))


def test_short_training_clearly_improves():
    """A tiny instance (25-step episodes, no penalty, 4000 env steps): the robots learn to head
    for their goals: the final distance to the goal drops from ~1.4 to well under half of it."""
    kw = dict(n_agents=2, collision_penalty=0.0, max_steps=25)
    torch.manual_seed(0)
    untrained = M.MADDPG(2, 2, 2, tiny_config())
    before = M.evaluate(untrained, BatchedPositionControl(50, **kw), 50)
    agents, hist = M.train(BatchedPositionControl(4, **kw), tiny_config(), seed=0)
    after = M.evaluate(agents, BatchedPositionControl(50, **kw), 50)
    assert after["mean_goal_distance"] < 0.5 * before["mean_goal_distance"], (before, after)
    assert after["mean_return"] > before["mean_return"] + 15
    assert hist["return"][-10:].mean() > hist["return"][:10].mean() + 10      # the curve rises
    assert set(hist) >= {"episode", "env_steps", "time", "return", "agent_returns", "success",
                         "collision", "min_distance", "critic_loss", "actor_loss"}
    assert hist["agent_returns"].shape == (len(hist["return"]), 2)
    assert hist["env_steps"][-1] == 4000 and np.all(np.diff(hist["env_steps"]) >= 0)
    assert np.isnan(hist["critic_loss"][0]) and np.isfinite(hist["critic_loss"][-1])


def test_same_seed_same_result_and_other_seed_differs():
    cfg = tiny_config(total_steps=800, learning_starts=300, updates_per_step=1)
    env = functools.partial(BatchedPositionControl, 4, observation="full", max_steps=20)
    a1, h1 = M.train(env(), cfg, seed=5)
    a2, h2 = M.train(env(), cfg, seed=5)
    _, h3 = M.train(env(), cfg, seed=6)
    for k in h1:
        if k != "time":
            np.testing.assert_array_equal(h1[k], h2[k], err_msg=k)
    for p, q in zip(a1.actors.parameters(), a2.actors.parameters()):
        assert torch.equal(p, q)
    assert not np.array_equal(h1["return"], h3["return"])


def test_batched_env_and_pettingzoo_env_train_identically():
    """The fast path (batched twin) and the generic path (a ParallelEnv) are the same training."""
    cfg = tiny_config(total_steps=900, n_envs=3, learning_starts=300)
    kw = dict(observation="full", collision_penalty=1.0, max_steps=15)
    _, h_batched = M.train(BatchedPositionControl(3, **kw), cfg, seed=2)
    _, h_generic = M.train(lambda: PositionControlEnv(**kw), cfg, seed=2)
    for k in ("return", "success", "collision", "min_distance", "critic_loss", "actor_loss"):
        np.testing.assert_allclose(h_batched[k], h_generic[k], rtol=1e-4, atol=1e-5, err_msg=k)


def test_independent_ddpg_critic_sees_only_own_obs_and_action():
    cen, dec = make_agents(True), make_agents(False)
    assert cen.critics.sizes[0] == N * (OBS + ACT) and dec.critics.sizes[0] == OBS + ACT
    cfg = tiny_config(total_steps=600, learning_starts=200, centralized=False)
    agents, hist = M.train(BatchedPositionControl(4, max_steps=15), cfg, seed=0)
    assert agents.critics.sizes[0] == 4 and np.isfinite(hist["critic_loss"][-1])


@pytest.mark.parametrize("shared_actor, shared_critic", [(False, False), (True, False), (True, True)])
def test_save_load_round_trip(tmp_path, shared_actor, shared_critic):
    cfg = tiny_config(total_steps=600, learning_starts=200, shared_actor=shared_actor,
                      shared_critic=shared_critic)
    agents, _ = M.train(BatchedPositionControl(4, observation="full", max_steps=15), cfg, seed=1)
    agents.save(tmp_path / "m.pt")
    back = M.MADDPG.load(tmp_path / "m.pt")
    assert back.config == agents.config and back.agents == agents.agents
    obs = np.random.default_rng(0).uniform(-1, 1, (7, 2, 4)).astype(np.float32)
    np.testing.assert_array_equal(back.act(obs), agents.act(obs))
    for name in ("actors", "critics", "actors_targ", "critics_targ"):
        for p, q in zip(getattr(back, name).parameters(), getattr(agents, name).parameters()):
            assert torch.equal(p, q)
    assert back.critic_opt.state_dict()["state"].keys() == agents.critic_opt.state_dict()["state"].keys()
    torch.save({"x": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a MADDPG checkpoint"):
        M.MADDPG.load(tmp_path / "other.pt")


def test_act_dict_and_array_and_errors():
    agents = M.MADDPG(2, 2, 2, M.MADDPGConfig(hidden=(8,)))
    env = PositionControlEnv()
    obs, _ = env.reset(seed=0)
    a = agents.act(obs)
    assert set(a) == {"agent_0", "agent_1"} and a["agent_0"].shape == (2,)
    np.testing.assert_allclose(np.stack([a["agent_0"], a["agent_1"]]),
                               agents.act(np.stack([obs["agent_0"], obs["agent_1"]])), atol=1e-7)
    noisy = agents.act(np.zeros((5, 2, 2)), explore=True, noise=10.0, rng=np.random.default_rng(0))
    assert noisy.shape == (5, 2, 2) and np.abs(noisy).max() <= 1.0 and (np.abs(noisy) == 1.0).any()
    with pytest.raises(ValueError, match="shape"):
        agents.act(np.zeros((2, 3)))
    with pytest.raises(KeyError, match="agent_1"):
        agents.act({"agent_0": np.zeros(2)})
    with pytest.raises(ValueError, match="rng"):
        agents.act(np.zeros((2, 2)), explore=True)


class ToyChase(ParallelEnv):
    """Another team task with Box spaces of other bounds and its own metric (like lecture 06's):
    two agents on a line must reach x = 3; actions in [-0.5, 0.5]; ends (terminated) when both arrive."""

    metadata = {"name": "toy_chase"}

    def __init__(self):
        self.possible_agents = ["p0", "p1"]
        self.agents = []

    @functools.cache  # noqa: B019
    def observation_space(self, agent):
        return spaces.Box(-10, 10, (1,), np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return spaces.Box(-0.5, 0.5, (1,), np.float32)

    def reset(self, seed=None, options=None):
        if seed is not None or not hasattr(self, "rng"):
            self.rng = np.random.default_rng(seed)
        self.x = self.rng.uniform(-1, 1, 2)
        self.t, self.agents = 0, list(self.possible_agents)
        self.max_abs_action = 0.0
        obs = {a: self.x[i:i + 1].astype(np.float32) for i, a in enumerate(self.agents)}
        return obs, {a: {} for a in self.agents}

    def step(self, actions):
        u = np.array([float(actions[a][0]) for a in self.agents])
        self.max_abs_action = max(self.max_abs_action, np.abs(u).max())
        self.x = self.x + u
        self.t += 1
        arrived = bool(np.all(np.abs(self.x - 3) < 0.3))
        out = self.t >= 30
        info = {"captured": arrived, "max_abs_action": self.max_abs_action, "label": "text is ignored"}
        obs = {a: self.x[i:i + 1].astype(np.float32) for i, a in enumerate(self.agents)}
        rew = {a: -abs(self.x[i] - 3) for i, a in enumerate(self.agents)}
        term, trunc = dict.fromkeys(self.agents, arrived), dict.fromkeys(self.agents, out and not arrived)
        infos = {a: dict(info) for a in self.agents}
        if arrived or out:
            self.agents = []
        return obs, rew, term, trunc, infos


def test_generic_parallel_env_with_other_bounds_and_metrics():
    cfg = tiny_config(total_steps=600, n_envs=2, learning_starts=200, updates_per_step=1)
    agents, hist = M.train(ToyChase, cfg, seed=0)
    assert "captured" in hist and "max_abs_action" in hist and "label" not in hist
    assert hist["max_abs_action"].max() <= 0.5 + 1e-6          # rescaled into the action box
    assert hist["max_abs_action"].max() > 0.4
    res = M.evaluate(agents, ToyChase(), episodes=3, seed=0)
    assert len(res["captured"]) == 3 and "mean_captured" in res


def test_bad_envs_and_configs():
    class Discrete(ToyChase):
        @functools.cache  # noqa: B019
        def action_space(self, agent):
            return spaces.Discrete(3)

    with pytest.raises(TypeError, match="Box"):
        M.train(Discrete(), tiny_config(total_steps=10))
    with pytest.raises(ValueError, match="total_steps"):
        M.MADDPGConfig(total_steps=0)
    with pytest.raises(ValueError, match="tau"):
        M.MADDPGConfig(tau=0.0)
    with pytest.raises(TypeError, match="centralized"):
        M.MADDPGConfig(centralized="yes")
    with pytest.raises(TypeError, match="shared_actor"):
        M.MADDPGConfig(shared_actor=1)
    with pytest.raises(TypeError, match="shared_critic"):
        M.MADDPGConfig(shared_critic="no")
    with pytest.raises(ValueError, match="noise_steps"):
        M.MADDPGConfig(noise_steps=0)
    with pytest.raises(ValueError, match="seed"):
        M.train(BatchedPositionControl(2), tiny_config(), seed=-1)


def test_a_metric_missing_in_some_episodes_is_nan_there():
    class Sometimes(ToyChase):
        episodes = 0

        def reset(self, seed=None, options=None):
            Sometimes.episodes += 1
            return super().reset(seed, options)

        def step(self, actions):
            out = super().step(actions)
            if not self.agents and Sometimes.episodes % 2:       # only every other episode
                for info in out[4].values():
                    info["bonus"] = 1.0
            return out

    cfg = tiny_config(total_steps=400, n_envs=1, learning_starts=400)
    _, hist = M.train(Sometimes, cfg, seed=0)
    n = len(hist["episode"])
    assert n >= 12 and all(len(v) == n for v in hist.values())
    assert 0 < np.isnan(hist["bonus"]).sum() < n and np.nansum(hist["bonus"]) > 0


def test_exploration_noise_decays_over_noise_steps_then_stays(monkeypatch):
    cfg = M.MADDPGConfig(total_steps=1000, action_noise=0.6, noise_final=0.1, noise_steps=400)
    sig = [M.exploration_sigma(cfg, t) for t in (0, 200, 400, 700, 1000)]
    np.testing.assert_allclose(sig, [0.6, 0.35, 0.1, 0.1, 0.1])
    whole = M.MADDPGConfig(total_steps=1000, action_noise=0.6, noise_final=0.1)  # None: the whole run
    np.testing.assert_allclose([M.exploration_sigma(whole, t) for t in (0, 500, 1000)], [0.6, 0.35, 0.1])
    # train draws its noise with this σ: record what act() is given after the warm-up
    given = []
    act = M.MADDPG.act

    def spy(self, obs, explore=False, noise=None, rng=None):
        if explore:
            given.append(noise)
        return act(self, obs, explore, noise, rng)

    monkeypatch.setattr(M.MADDPG, "act", spy)
    quiet = tiny_config(total_steps=800, learning_starts=400, action_noise=0.5, noise_final=0.0,
                        noise_steps=600)
    M.train(BatchedPositionControl(4, max_steps=15), quiet, seed=0)
    steps = np.arange(400, 800, 4)                          # 4 copies: one act() per 4 transitions
    np.testing.assert_allclose(given, [M.exploration_sigma(quiet, t) for t in steps])
    assert given[0] == pytest.approx(0.5 * (1 - 400 / 600)) and given[-1] == 0.0
