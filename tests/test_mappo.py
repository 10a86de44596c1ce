"""course_lib.algos.mappo: the multi-agent parts by hand, sharing, CTDE inputs, a short run that learns."""

import numpy as np
import pytest
import torch

from course_lib.algos import mappo, ppo
from course_lib.algos.gae import compute_gae
from course_lib.algos.mappo import MAPPOAgent, MAPPOConfig, MAPPONetworks, agent_gae, evaluate, train
from course_lib.envs.position_control import BatchedPositionControl, PositionControlEnv

CODE3 = {"observation": "full", "collision_penalty": 1.0}  # the lecture's Code 3 setting


def _nets(share=True, centralized=False, n_agents=2, obs_dim=4, state_dim=4, seed=0):
    torch.manual_seed(seed)
    return MAPPONetworks(n_agents, obs_dim, state_dim, 2, hidden=(16, 16), log_std_init=-0.5,
                         share_parameters=share, centralized_critic=centralized)


# ---- the losses are lecture 04's (tested in test_ppo.py), used on all agents' samples --------

def test_losses_are_ppos():
    assert mappo.clipped_surrogate_loss is ppo.clipped_surrogate_loss
    assert mappo.clipped_value_loss is ppo.clipped_value_loss
    assert issubclass(mappo.GaussianPolicy, ppo.ActorCritic)


def test_minibatch_update_losses_by_hand():
    """The reported −L^CLIP and L^V of one step equal eqs. (27), (35) computed in numpy."""
    nets = _nets()
    B, N, eps = 3, 2, 0.2
    g = torch.Generator().manual_seed(1)
    obs, act = torch.randn(B, N, 4, generator=g), torch.randn(B, N, 2, generator=g)
    with torch.no_grad():
        logp = nets.log_prob(obs, act)
        values = nets.value(obs)
    ratio = np.array([[0.5, 1.0], [1.5, 1.1], [0.9, 1.3]])       # r_i(θ) per (sample, agent)
    adv = np.array([[1.0, -1.0], [1.0, -2.0], [0.5, 3.0]])
    old_logp = logp - torch.log(torch.as_tensor(ratio, dtype=torch.float32))
    a = (adv - adv.mean()) / (adv.std(ddof=1) + 1e-8)            # normalized over all agents
    clip = np.clip(ratio, 1 - eps, 1 + eps)                       # eq. (28), corrected
    expected_pl = -np.mean(np.minimum(ratio * a, clip * a))      # eq. (27), mean over i and samples
    slip = np.where(ratio > 1 + eps, 1 - eps, clip)               # the lecture's eq. (28)
    slipped_pl = -np.mean(np.minimum(ratio * a, slip * a))
    v = values.numpy().astype(np.float64)
    v_old = v - np.array([[0.5, -0.1], [0.0, 0.3], [-0.4, 0.05]])
    y = v_old + np.array([[1.0, 1.0], [-1.0, 0.2], [0.0, -0.5]])
    v_clip = v_old + np.clip(v - v_old, -eps, eps)
    expected_vl = 0.5 * np.mean(np.maximum((v - y) ** 2, (v_clip - y) ** 2))  # eq. (35)
    opt = torch.optim.Adam(nets.parameters(), lr=1e-3)
    f32 = lambda x: torch.as_tensor(x, dtype=torch.float32)  # noqa: E731
    stats = mappo.mappo_minibatch_update(nets, opt, obs, None, act, old_logp, f32(adv), f32(y),
                                         f32(v_old), eps, eps, 0.5, 0.0, 10.0)
    assert stats["policy_loss"] == pytest.approx(expected_pl, abs=1e-5)
    assert stats["policy_loss"] != pytest.approx(slipped_pl, abs=1e-3)
    assert stats["value_loss"] == pytest.approx(expected_vl, abs=1e-5)
    assert stats["clip_fraction"] == pytest.approx(3 / 6)         # 0.5, 1.5, 1.3 outside [0.8, 1.2]


# ---- GAE per agent over (T, n_envs, n_agents) --------------------------------------------------

def test_agent_gae_by_hand():
    # T=3, one env, two agents with different rewards; the episode is truncated after step 1
    r = torch.tensor([[[1.0, 0.0]], [[2.0, -1.0]], [[0.0, 1.0]]])
    v = torch.tensor([[[0.5, 0.2]], [[1.0, -0.5]], [[0.0, 0.0]]])
    v_next = torch.tensor([[[1.0, -0.5]], [[3.0, 2.0]], [[1.0, 1.0]]])
    term = torch.zeros(3, 1, dtype=torch.bool)
    trunc = torch.tensor([[False], [True], [False]])
    g, lam = 0.9, 0.5
    adv, ret = agent_gae(r, v, v_next, term, trunc, g, lam)
    assert adv.shape == (3, 1, 2)
    # agent 0: δ = 1+0.9·1−0.5 = 1.4, 2+0.9·3−1 = 3.7, 0+0.9·1−0 = 0.9
    #          Â_1 = 3.7 (truncation: nothing flows back from step 2), Â_0 = 1.4 + 0.45·3.7
    # agent 1: δ = 0−0.45−0.2 = −0.65, −1+1.8+0.5 = 1.3, 1+0.9 = 1.9
    expected = np.array([[1.4 + 0.45 * 3.7, -0.65 + 0.45 * 1.3], [3.7, 1.3], [0.9, 1.9]])
    np.testing.assert_allclose(adv[:, 0].numpy(), expected, rtol=1e-6)
    np.testing.assert_allclose(ret.numpy(), (adv + v).numpy())
    # and each agent's column is lecture 02's single-agent GAE
    for i in range(2):
        a_i, _ = compute_gae(r[:, 0, i].numpy(), v[:, 0, i].numpy(), v_next[:, 0, i].numpy(),
                             term[:, 0].numpy(), trunc[:, 0].numpy(), g, lam)
        np.testing.assert_allclose(adv[:, 0, i].numpy(), a_i, rtol=1e-6)


# ---- parameter sharing and the critic's input -----------------------------------------------------

def _grads(nets, loss):
    nets.zero_grad()
    loss.backward()
    return [None if p.grad is None else p.grad.clone() for p in nets.parameters()]


def test_parameter_sharing_is_one_parameter_set_trained_by_all_agents():
    shared, separate = _nets(share=True), _nets(share=False)
    assert len(shared.actors) == 1 and len(shared.critics) == 1
    assert len(separate.actors) == 2 and len(separate.critics) == 2
    # sharing: the number of parameters does not grow with the agents (only the one-hot input)
    n3 = sum(p.numel() for p in _nets(n_agents=3, obs_dim=4, state_dim=6).actors.parameters())
    n2 = sum(p.numel() for p in shared.actors.parameters())
    assert n3 - n2 == 16  # one more one-hot input column into the first 16-unit layer

    obs, act = torch.randn(5, 2, 4), torch.randn(5, 2, 2)
    for nets in (shared, separate):
        g0 = _grads(nets, nets.log_prob(obs, act)[:, 0].sum())
        g1 = _grads(nets, nets.log_prob(obs, act)[:, 1].sum())
        g01 = _grads(nets, nets.log_prob(obs, act).sum())
        actor_params = [i for i, p in enumerate(nets.parameters())
                        if any(p is q for q in nets.actors.parameters())]
        for i in actor_params:
            a, b, ab = (x[i] if x[i] is not None else 0 for x in (g0, g1, g01))
            torch.testing.assert_close(ab, a + b)   # both agents' terms reach the parameters
        if nets is shared:  # every shared parameter is moved by agent 0's AND agent 1's samples
            assert all(g0[i].abs().sum() > 0 and g1[i].abs().sum() > 0 for i in actor_params)
        else:  # separate actors: agent 0's loss leaves agent 1's actor alone
            own1 = {id(p) for p in nets.actors[1].parameters()}
            for i, p in enumerate(nets.parameters()):
                if id(p) in own1:
                    assert g0[i] is None or g0[i].abs().sum() == 0


def test_critic_inputs_per_agent_and_centralized():
    obs, state = torch.randn(6, 2, 4), torch.randn(6, 4)
    per_agent = _nets(centralized=False)
    v = per_agent.value(obs)
    obs2 = obs.clone()
    obs2[:, 1] += 1.0                              # change agent 1's observation only
    v2 = per_agent.value(obs2)
    torch.testing.assert_close(v[:, 0], v2[:, 0])  # V(s_i) of agent 0 sees only s_0 (eq. 30)
    assert not torch.allclose(v[:, 1], v2[:, 1])
    central = _nets(centralized=True)
    assert central.critics[0][0].in_features == 4 + 2   # global state + one-hot agent index
    vc = central.value(obs, state)
    torch.testing.assert_close(vc, central.value(obs2, state))   # V(s): the observations do not enter
    assert not torch.allclose(vc, central.value(obs, state + 1.0))
    assert not torch.allclose(vc[:, 0], vc[:, 1])  # the one-hot index tells the agents apart
    with pytest.raises(ValueError, match="global state"):
        central.value(obs)


def test_training_feeds_the_global_state_to_a_centralized_critic():
    """Two envs that differ only in what ``state()`` returns: only V(s) training notices."""
    calls = []

    class OtherState(BatchedPositionControl):
        def state(self):
            s = super().state()
            calls.append(s.shape)
            return s[:, ::-1] ** 2        # a different "global state", same shape

    def run(env_cls, centralized):
        cfg = MAPPOConfig(n_envs=4, n_steps=10, total_steps=80, centralized_critic=centralized,
                          env_kwargs=CODE3)
        return train(cfg, seed=0, env=env_cls(4, **CODE3), progress=False)[1]

    h_c, h_c_other = run(BatchedPositionControl, True), run(OtherState, True)
    assert calls and all(c == (4, 4) for c in calls)
    assert h_c["value_loss"] != h_c_other["value_loss"]          # V(s) sees env.state()
    h_d, h_d_other = run(BatchedPositionControl, False), run(OtherState, False)
    assert h_d["value_loss"] == h_d_other["value_loss"]          # V(s_i) does not
    assert h_d["policy_loss"] == h_d_other["policy_loss"]


# ---- training, determinism, save/load ---------------------------------------------------------

@pytest.fixture(scope="module")
def code3_run():
    cfg = MAPPOConfig(total_steps=48_000, env_kwargs=CODE3, eval_every=10, eval_episodes=50)
    return train(cfg, seed=0, progress=False)


def test_short_training_improves_clearly(code3_run):
    agent, h = code3_run
    assert h["eval_steps"][0] == 0 and h["eval_steps"][-1] == 48_000
    before = h["eval_return"][0], h["eval_success_rate"][0]
    after = evaluate(agent, 100)
    assert before[1] == 0.0                                  # the untrained policy never arrives
    assert after["success_rate"] >= 0.9, after
    assert after["mean_return"] > before[0] + 40, (before, after)
    # (avoiding each other takes longer: the collision rate falls later, see the lecture)
    assert h["success_rate"][-1] > h["success_rate"][0]
    assert np.all(np.diff(h["steps"]) == 16 * 50) and np.all(np.diff(h["seconds"]) > 0)
    assert all(np.isfinite(h[k]).all() for k in ("approx_kl", "clip_fraction", "policy_loss"))


def test_same_seed_same_training_different_seed_differs():
    cfg = MAPPOConfig(n_envs=4, n_steps=50, total_steps=400, env_kwargs=CODE3, share_parameters=False)
    (a1, h1), (a2, h2), (_, h3) = (train(cfg, seed=s, progress=False) for s in (3, 3, 4))
    assert h1["policy_loss"] == h2["policy_loss"] and h1["episode_return"] == h2["episode_return"]
    for p, q in zip(a1.nets.parameters(), a2.nets.parameters()):
        assert torch.equal(p, q)
    assert h1["policy_loss"] != h3["policy_loss"]


def test_save_load_round_trip(code3_run, tmp_path):
    agent, _ = code3_run
    agent.save(tmp_path / "mappo.pt")
    back = MAPPOAgent.load(tmp_path / "mappo.pt")
    assert back.config == agent.config
    obs = BatchedPositionControl(7, **CODE3).reset(seed=1)
    np.testing.assert_array_equal(back.act(obs), agent.act(obs))
    assert evaluate(back, 20) == evaluate(agent, 20)


def test_act_on_the_pettingzoo_env_matches_the_batched_evaluation(code3_run):
    """Decentralized execution in the Parallel API env: the same episodes as the batched twin."""
    agent, _ = code3_run
    env = PositionControlEnv(**CODE3)
    succ, coll = [], []
    for k in range(5):
        obs, infos = env.reset(seed=10_000 + k)
        while env.agents:
            obs, _, _, _, infos = env.step(agent.act(obs))   # a dict in, a dict out
        succ.append(infos["agent_0"]["success"])
        coll.append(infos["agent_0"]["collision"])
    ev = evaluate(agent, 5, seed=10_000)
    assert ev["success_rate"] == np.mean(succ) and ev["collision_rate"] == np.mean(coll)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="n_envs must be a positive integer"):
        MAPPOConfig(n_envs=0)
    with pytest.raises(ValueError, match="clip must be in"):
        MAPPOConfig(clip=1.5)
    with pytest.raises(ValueError, match="less than one rollout"):
        train(MAPPOConfig(total_steps=10, env_kwargs=CODE3), progress=False)
    agent = MAPPOAgent(_nets(), ppo.ObsNormalizer(4), ppo.ObsNormalizer(4), MAPPOConfig(),
                       -np.ones(2), np.ones(2), 4, 4)
    with pytest.raises(ValueError, match=r"obs must have shape \(2, 4\)"):
        agent.act(np.zeros((2, 2)))
