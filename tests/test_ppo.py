"""course_lib.algos.ppo: the losses by hand, the pieces against torch/numpy, a short run that learns."""

import numpy as np
import pytest
import torch

from course_lib.algos import ppo
from course_lib.algos.ppo import (
    ActorCritic,
    ObsNormalizer,
    PPOAgent,
    PPOConfig,
    RunningMeanStd,
    clipped_surrogate_loss,
    clipped_value_loss,
    evaluate,
    train,
)

PENDULUM = dict(env_id="Pendulum-v1", n_envs=16, n_steps=128, total_steps=40_960, batch_size=512,
                lr=2e-3, n_epochs=10, gamma=0.95, lam=0.95, clip=0.2, seed=0, anneal_lr=True)


def test_clipped_surrogate_by_hand():
    ratio = torch.tensor([0.5, 1.0, 1.5, 0.5, 1.5])
    adv = torch.tensor([1.0, -1.0, 1.0, -1.0, -1.0])
    # min(r A, clip(r, 0.8, 1.2) A): 0.5, -1, 1.2 (capped), -0.8 (pessimistic), -1.5
    expected = -np.mean([0.5, -1.0, 1.2, -0.8, -1.5])
    loss = clipped_surrogate_loss(torch.log(ratio), torch.zeros(5), adv, clip=0.2)
    assert loss.item() == pytest.approx(expected)
    # the lecture's eq. (28) slip maps r > 1+ε to 1−ε: that would give 0.8 for the third entry
    slipped = -np.mean([0.5, -1.0, 0.8, -0.8, -1.5])
    assert loss.item() != pytest.approx(slipped)


def test_surrogate_gradient_vanishes_outside_the_clip_range():
    logp = torch.log(torch.tensor([1.5, 0.5, 1.1])).requires_grad_()
    adv = torch.tensor([1.0, -1.0, 1.0])
    clipped_surrogate_loss(logp, torch.zeros(3), adv, clip=0.2).backward()
    # r=1.5 with A>0 and r=0.5 with A<0 are clipped: no gradient; r=1.1 inside: d/dlogp = -r A / 3
    np.testing.assert_allclose(logp.grad.numpy(), [0.0, 0.0, -1.1 / 3], atol=1e-6)


def test_clipped_value_loss_by_hand():
    v = torch.tensor([1.0, 3.0, 0.0])
    v_old = torch.tensor([0.0, 2.5, 0.0])
    y = torch.tensor([0.0, 3.0, 1.0])
    # unclipped errors: 1, 0, 1; clipped V (ε=0.2): 0.2, 2.7, 0.0 -> errors 0.04, 0.09, 1
    assert clipped_value_loss(v, v_old, y, 0.2).item() == pytest.approx(0.5 * np.mean([1.0, 0.09, 1.0]))
    assert clipped_value_loss(v, v_old, y, None).item() == pytest.approx(0.5 * np.mean([1.0, 0.0, 1.0]))


def test_gaussian_log_prob_and_entropy_match_torch():
    net = ActorCritic(5, 3, log_std_init=-0.3)
    obs, act = torch.randn(7, 5), torch.randn(7, 3)
    d = net.dist(obs)
    torch.testing.assert_close(net.log_prob(obs, act), d.log_prob(act).sum(-1))
    torch.testing.assert_close(net.entropy(), d.entropy().sum(-1)[0])


def test_running_mean_std_matches_numpy():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)) for n in (5, 50, 1, 200)]
    rms = RunningMeanStd(4)
    for b in batches:
        rms.update(b)
    allx = np.concatenate(batches)
    np.testing.assert_allclose(rms.mean, allx.mean(axis=0), atol=1e-4)
    np.testing.assert_allclose(rms.var, allx.var(axis=0), rtol=1e-3)
    norm = ObsNormalizer(4)
    norm.rms = rms
    z = norm(allx)
    np.testing.assert_allclose(z.mean(axis=0), 0, atol=1e-3)
    np.testing.assert_allclose(z.std(axis=0), 1, atol=1e-3)


@pytest.mark.parametrize("kwargs,match", [
    ({"n_envs": 0}, "n_envs must be a positive integer"),
    ({"n_envs": 3, "n_steps": 10, "batch_size": 4}, "multiple of batch_size"),
    ({"gamma": 1.5}, "gamma must be in"),
    ({"clip": 0.0}, "clip must be in"),
])
def test_config_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PPOConfig(**kwargs)


def test_vector_env_keeps_the_final_observation():
    env = ppo.make_vec_env("Pendulum-v1", 2, seed=0)
    env.reset(seed=[0, 1])
    for _ in range(200):  # Pendulum truncates at 200 steps
        obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert trunc.all() and not term.any()
    assert info["final_obs"][0].shape == (3,) and not np.allclose(info["final_obs"][0], obs[0])
    env.close()


@pytest.fixture(scope="module")
def pendulum_run():
    torch.set_num_threads(1)
    agent, history = train(PPOConfig(**PENDULUM), progress=False)
    return agent, history


def test_short_pendulum_run_improves_clearly(pendulum_run):
    agent, history = pendulum_run
    untrained = PPOAgent(ActorCritic(3, 1), ObsNormalizer(3, False), agent.config,
                         agent.action_low, agent.action_high)
    before = evaluate(untrained, episodes=10).mean()
    after = evaluate(agent, episodes=10).mean()
    assert before < -900  # the untrained policy mostly lets the pendulum hang
    assert after > before + 400, (before, after)
    for key in ("approx_kl", "clip_fraction", "explained_variance", "entropy", "policy_loss",
                "value_loss", "fps", "lr"):
        assert len(history[key]) == len(history["steps"]) and np.isfinite(history[key]).all()
    assert history["lr"][0] == PENDULUM["lr"] and history["lr"][-1] < history["lr"][0]


def test_same_seed_same_training():
    cfg = PPOConfig(**{**PENDULUM, "total_steps": 4096})
    _, h1 = train(cfg, progress=False)
    _, h2 = train(cfg, progress=False)
    assert h1["policy_loss"] == h2["policy_loss"] and h1["approx_kl"] == h2["approx_kl"]


def test_save_load_round_trip(pendulum_run, tmp_path):
    agent, _ = pendulum_run
    agent.save(tmp_path / "agent.pt")
    again = PPOAgent.load(tmp_path / "agent.pt")
    obs = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_array_equal(agent.act(obs), again.act(obs))
    np.testing.assert_array_equal(agent.obs_norm.rms.mean, again.obs_norm.rms.mean)
    np.testing.assert_array_equal(evaluate(agent, 3, seed=5), evaluate(again, 3, seed=5))


def test_evaluation_does_not_depend_on_batching(pendulum_run):
    agent, _ = pendulum_run
    # batches of another shape may round differently in the last bit (the pendulum forgives it)
    np.testing.assert_allclose(evaluate(agent, 4, seed=1, n_envs=1), evaluate(agent, 4, seed=1, n_envs=3),
                               rtol=1e-5)
    # with the same n_envs an episode's return depends only on its start, not on the episodes
    # beside it or how many there are: bit for bit
    four = evaluate(agent, 4, seed=1)
    for i in range(4):
        assert evaluate(agent, 1, seed=1 + i)[0] == four[i]
    assert evaluate(agent, 2, seed=3).tolist() == four[2:].tolist()


def test_log_std_bounds_clamp_exploration():
    net = ActorCritic(3, 2, log_std_init=0.0, log_std_bounds=(-2.0, -0.5))
    assert torch.equal(net.log_std, torch.full((2,), -0.5))
    net.entropy().backward()  # beyond the bound: no gradient pushes it further
    assert torch.equal(net._log_std.grad, torch.zeros(2))


def test_training_can_continue_from_an_agent(pendulum_run, tmp_path):
    agent, _ = pendulum_run
    cfg = PPOConfig(**{**PENDULUM, "total_steps": 2048, "lr": 0.0})  # lr 0: nothing may change
    again, _ = train(cfg, progress=False, init=agent)
    for (k, a), b in zip(agent.net.state_dict().items(), again.net.state_dict().values()):
        torch.testing.assert_close(a, b, msg=k)
    # the observation statistics carry over (and keep being updated)
    assert again.obs_norm.rms.count > agent.obs_norm.rms.count
    agent.save(tmp_path / "a.pt")
    sd = torch.load(tmp_path / "a.pt", weights_only=True)
    sd["state_dict"]["log_std"] = sd["state_dict"].pop("_log_std")  # a checkpoint of an older version
    torch.save(sd, tmp_path / "old.pt")
    np.testing.assert_array_equal(PPOAgent.load(tmp_path / "old.pt").act(np.zeros(3)), agent.act(np.zeros(3)))


def test_diagnostics_are_those_of_the_minibatch_before_the_step():
    torch.manual_seed(0)
    net = ActorCritic(3, 2, hidden=(8, 8))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    obs, act = torch.randn(32, 3), torch.randn(32, 2)
    old_logp = net.log_prob(obs, act).detach() + 0.3 * torch.randn(32)
    adv, ret, old_v = torch.randn(32), torch.randn(32), torch.randn(32)
    with torch.no_grad():
        logp, v = net.log_prob(obs, act), net.value(obs)
    ratio = (logp - old_logp).exp()
    stats = ppo.ppo_minibatch_update(net, opt, obs, act, old_logp, adv, ret, old_v, 0.2, 0.5, 0.5, 0.01, 0.5)
    assert set(stats) == set(ppo.DIAGNOSTICS)
    adv_n = (adv - adv.mean()) / (adv.std() + 1e-8)
    assert stats["policy_loss"] == pytest.approx(clipped_surrogate_loss(logp, old_logp, adv_n, 0.2).item(),
                                                 rel=1e-5)
    assert stats["value_loss"] == pytest.approx(clipped_value_loss(v, old_v, ret, 0.5).item(), rel=1e-5)
    assert stats["approx_kl"] == pytest.approx(((ratio - 1) - (logp - old_logp)).mean().item(), rel=1e-5)
    assert stats["clip_fraction"] == pytest.approx(((ratio - 1).abs() > 0.2).float().mean().item())
    with torch.no_grad():
        assert not torch.equal(net.log_prob(obs, act), logp)  # the step changed the policy


@pytest.mark.parametrize("clip_value", [None, 0.2])
def test_compiled_update_matches_the_eager_one(clip_value):
    """PPOConfig(compile=True)'s update: the same maths as ppo_minibatch_update, to float rounding."""
    torch.manual_seed(1)
    nets = [ActorCritic(3, 2, hidden=(16, 16), log_std_bounds=(-3.0, -0.2)) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    opts = [torch.optim.Adam(n.parameters(), lr=3e-3, eps=1e-5) for n in nets]
    fns = [ppo.ppo_minibatch_update, ppo.compiled_minibatch_update()]
    for _ in range(30):
        obs, act = torch.randn(64, 3), torch.randn(64, 2)
        args = (obs, act, torch.randn(64) - 2.0, torch.randn(64), torch.randn(64), torch.randn(64), 0.18,
                clip_value, 0.5, 0.01, 0.5)
        s0, s1 = (f(n, o, *args) for f, n, o in zip(fns, nets, opts))
        for k in ppo.DIAGNOSTICS:
            assert s1[k] == pytest.approx(s0[k], rel=1e-4, abs=1e-6), k
    for (k, a), b in zip(nets[0].state_dict().items(), nets[1].state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5, msg=k)
    assert not torch.equal(nets[0].mu[0].weight, ActorCritic(3, 2, hidden=(16, 16)).mu[0].weight)


def test_compiled_training_follows_the_eager_one():
    cfg = dict(PENDULUM, total_steps=4096)
    _, eager = train(PPOConfig(**cfg), progress=False)
    _, comp = train(PPOConfig(**cfg, compile=True), progress=False)
    np.testing.assert_allclose(comp["policy_loss"], eager["policy_loss"], rtol=1e-2, atol=1e-4)
    np.testing.assert_allclose(comp["episode_return"], eager["episode_return"], rtol=1e-3)


@pytest.mark.parametrize("max_norm", [0.05, 1e3])
def test_clip_grad_norm_is_torchs_bit_for_bit(max_norm):
    torch.manual_seed(2)
    nets = [ActorCritic(5, 2, hidden=(16, 16)) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    obs, act = torch.randn(40, 5), torch.randn(40, 2)
    for n in nets:
        (n.log_prob(obs, act).mean() + n.value(obs).pow(2).mean()).backward()
    ours = ppo.clip_grad_norm(list(nets[0].parameters()), max_norm)
    ref = torch.nn.utils.clip_grad_norm_(nets[1].parameters(), max_norm)
    assert torch.equal(ours, ref)
    for a, b in zip(nets[0].parameters(), nets[1].parameters()):
        assert torch.equal(a.grad, b.grad)
    norm = torch.linalg.vector_norm(torch.cat([p.grad.reshape(-1) for p in nets[0].parameters()]))
    assert norm.item() == pytest.approx(min(max_norm, ref.item()), rel=1e-5)  # clipped only when above
    assert ppo.clip_grad_norm(list(ActorCritic(5, 2).parameters()), max_norm).item() == 0.0  # no grads


def test_sample_is_the_distributions_sample_and_log_prob():
    net = ActorCritic(5, 3, log_std_init=-0.4)
    obs = torch.randn(9, 5)
    a, logp = net.sample(obs, torch.Generator().manual_seed(3))
    d = net.dist(obs)
    expected = d.mean + d.stddev * torch.randn(d.mean.shape, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, expected)  # the same numbers, bit for bit (the rollout relies on it)
    assert torch.equal(logp, d.log_prob(a).sum(-1))


def test_sigma_schedule_lowers_the_bound_linearly():
    steps = 8 * 64
    cfg = PPOConfig(env_id="Pendulum-v1", n_envs=8, n_steps=64, total_steps=4 * steps, batch_size=256,
                    n_epochs=1, log_std_bounds=(-5.0, -0.5), log_std_max_final=-1.3, seed=0, compile=False)
    seen = []
    train(cfg, progress=False, callback=lambda h, agent: seen.append(agent.net.bounds[1]))
    # the bound in force during update k is hi + (final - hi) * k / 4 (the lr's horizon)
    np.testing.assert_allclose(seen, [-0.5, -0.7, -0.9, -1.1], atol=1e-12)
    net = ActorCritic(3, 1, log_std_init=0.0, log_std_bounds=(-5.0, -0.5))
    net.bounds = (-5.0, seen[-1])
    assert net.log_std.item() == pytest.approx(-1.1)  # sigma = min(exp(learned), exp(bound))


def test_sigma_schedule_can_start_late():
    steps = 8 * 64
    cfg = PPOConfig(env_id="Pendulum-v1", n_envs=8, n_steps=64, total_steps=6 * steps, batch_size=256,
                    n_epochs=1, log_std_bounds=(-5.0, -0.5), log_std_max_final=-1.3,
                    log_std_decay_start=2 * steps, seed=0, compile=False)
    seen = []
    train(cfg, progress=False, callback=lambda h, agent: seen.append(agent.net.bounds[1]))
    # hi holds up to step 1024, then falls linearly to the final bound at the horizon (3072)
    np.testing.assert_allclose(seen, [-0.5, -0.5, -0.5, -0.7, -0.9, -1.1], atol=1e-12)
    for bad, match in (({"log_std_decay_start": 6 * steps}, "below the σ schedule's end"),
                       ({"log_std_decay_start": -1}, "log_std_decay_start"),
                       ({"log_std_decay_start": True}, "log_std_decay_start"),
                       ({"log_std_max_final": None}, "needs log_std_max_final")):
        with pytest.raises(ValueError, match=match):
            PPOConfig(**{**cfg.__dict__, **bad})


@pytest.mark.skipif(ppo.cxx_compiler() is None, reason="torch.compile on CPU needs a C++ compiler")
def test_compiled_update_compiles_once_while_the_sigma_bound_moves():
    """The bound changes every update; it must not be a constant of the compiled loss (before
    the fix: one compilation per update, up to dynamo's limit of 8, then eager)."""
    import torch._dynamo
    import torch._dynamo.utils

    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    cfg = PPOConfig(env_id="Pendulum-v1", n_envs=4, n_steps=64, total_steps=3 * 256, batch_size=64,
                    n_epochs=1, log_std_bounds=(-5.0, -0.5), log_std_max_final=-1.5, compile=True, seed=0)
    agent, _ = train(cfg, progress=False)
    assert agent.net.bounds[1] == pytest.approx(-0.5 - 2 / 3)  # the bound did move
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == 1


def test_sigma_schedule_survives_save_and_load(tmp_path):
    cfg = PPOConfig(env_id="Pendulum-v1", n_envs=8, n_steps=64, total_steps=2 * 512, batch_size=256,
                    n_epochs=1, log_std_bounds=(-5.0, -0.5), log_std_max_final=-2.5, seed=0, compile=False)
    agent, _ = train(cfg, progress=False)
    agent.save(tmp_path / "s.pt")
    again = PPOAgent.load(tmp_path / "s.pt")
    assert again.net.bounds == agent.net.bounds and agent.net.bounds[1] == pytest.approx(-1.5)
    assert torch.equal(again.net.log_std, agent.net.log_std)


def test_compile_is_chosen_where_it_pays(monkeypatch, capsys):
    small, large = PPOConfig(batch_size=64), PPOConfig(batch_size=512)
    assert small.compile is None and ppo.choose_update(large) is ppo.ppo_minibatch_update
    assert ppo.choose_update(PPOConfig(batch_size=64, compile=False)) is ppo.ppo_minibatch_update
    if ppo.cxx_compiler() is not None:
        assert ppo.choose_update(small) is not ppo.ppo_minibatch_update
    monkeypatch.setenv("PATH", "/nonexistent")
    monkeypatch.delenv("CXX", raising=False)
    assert ppo.cxx_compiler() is None
    assert ppo.choose_update(small) is ppo.ppo_minibatch_update  # falls back, and says so
    assert "no C++ compiler found" in capsys.readouterr().out
    with pytest.raises(RuntimeError, match="needs a C.. compiler"):
        ppo.choose_update(PPOConfig(batch_size=64, compile=True))


def test_a_failing_compilation_falls_back_to_the_eager_update(monkeypatch, capsys):
    def broken(fn, **kwargs):
        def fail(*args):
            raise RuntimeError("inductor: no working compiler\nmore")
        return fail

    monkeypatch.setattr(torch, "compile", broken)
    torch.manual_seed(0)
    nets = [ActorCritic(3, 2, hidden=(8, 8)) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    opts = [torch.optim.Adam(n.parameters(), lr=1e-2) for n in nets]
    args = (torch.randn(16, 3), torch.randn(16, 2), torch.randn(16), torch.randn(16), torch.randn(16),
            torch.randn(16), 0.2, None, 0.5, 0.0, 0.5)
    s0 = ppo.ppo_minibatch_update(nets[0], opts[0], *args)
    s1 = ppo.compiled_minibatch_update(fallback=True)(nets[1], opts[1], *args)
    assert s0 == s1  # the eager update, bit for bit
    assert "torch.compile failed (RuntimeError: inductor: no working compiler)" in capsys.readouterr().out
    with pytest.raises(RuntimeError, match="no working compiler"):
        ppo.compiled_minibatch_update()(nets[1], opts[1], *args)


def test_mean_bound_penalty_by_hand():
    """ppo_loss(bound_coef=c) adds c · mean_i Σ_j max(0, |μ_j(s_i)| − 1)², nothing else."""
    torch.manual_seed(3)
    net = ActorCritic(3, 2, hidden=(8, 8))
    with torch.no_grad():
        net.mu[-1].bias.copy_(torch.tensor([1.6, -2.5]))  # means outside the box
    obs, act = torch.randn(16, 3), torch.randn(16, 2)
    args = (net, obs, act, torch.randn(16), torch.randn(16), torch.randn(16), torch.randn(16), 0.2, None, 0.5,
            0.0)
    plain, d0 = ppo.ppo_loss(*args)
    with_penalty, d1 = ppo.ppo_loss(*args, bound_coef=0.3)
    with torch.no_grad():
        mu = net.mu(obs).numpy()
    expected = 0.3 * np.mean(np.sum(np.maximum(0.0, np.abs(mu) - 1.0) ** 2, axis=1))
    assert expected > 0.1
    assert (with_penalty - plain).item() == pytest.approx(expected, rel=1e-5)
    assert torch.equal(d0, d1)  # the diagnostics are the PPO terms alone
    with torch.no_grad():
        net.mu[-1].bias.zero_()
        net.mu[-1].weight.zero_()  # every mean 0, inside the box: no penalty
    assert ppo.ppo_loss(*args, bound_coef=0.3)[0].item() == ppo.ppo_loss(*args)[0].item()


def test_mean_bound_penalty_pulls_saturated_means_back_into_the_box():
    """Where every sample is clipped to the same action (zero advantages here: no surrogate
    gradient at all), the penalty alone moves a mean of 3 towards the box, and stops at its edge
    (plain gradient descent: no momentum to carry it further)."""
    torch.manual_seed(4)
    net = ActorCritic(3, 1, hidden=(8, 8))
    with torch.no_grad():
        net.mu[-1].bias.fill_(3.0)
    opt = torch.optim.SGD(net.parameters(), lr=0.05)
    obs = torch.randn(64, 3)
    zeros = torch.zeros(64)
    for _ in range(300):
        act = net.sample(obs)[0].detach()
        old_logp = net.log_prob(obs, act).detach()
        ppo.ppo_minibatch_update(net, opt, obs, act, old_logp, zeros, zeros, zeros, 0.2, None, 0.0, 0.0, 10.0,
                                 bound_coef=1.0)
    with torch.no_grad():
        mu = net.mu(obs)
    assert mu.max().item() < 1.05 and mu.min().item() > 0.8


def test_mean_bound_coef_is_checked():
    for bad in (-0.1, float("nan"), float("inf"), True, "0.1"):
        with pytest.raises(ValueError, match="mean_bound_coef"):
            PPOConfig(mean_bound_coef=bad)
    with pytest.raises(ValueError, match=r"outside \[-1, 1\].*Pendulum-v1"):
        train(PPOConfig(**{**PENDULUM, "total_steps": 2048, "mean_bound_coef": 0.1}), progress=False)


def test_compiled_update_applies_the_mean_bound_penalty():
    torch.manual_seed(5)
    nets = [ActorCritic(3, 2, hidden=(16, 16)) for _ in range(3)]
    for n in nets:
        n.load_state_dict(nets[0].state_dict())
        with torch.no_grad():
            n.mu[-1].bias.fill_(2.0)
    opts = [torch.optim.Adam(n.parameters(), lr=3e-3, eps=1e-5) for n in nets]
    fns = [ppo.ppo_minibatch_update, ppo.compiled_minibatch_update()]
    obs, act = torch.randn(64, 3), torch.randn(64, 2)
    args = (obs, act, torch.randn(64) - 2.0, torch.randn(64), torch.randn(64), torch.randn(64), 0.18, None,
            0.5, 0.0, 0.5)
    for _ in range(5):
        for f, n, o in zip(fns, nets, opts):
            f(n, o, *args, bound_coef=0.5)
        ppo.ppo_minibatch_update(nets[2], opts[2], *args)  # the same steps without the penalty
    for (k, a), b in zip(nets[0].state_dict().items(), nets[1].state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5, msg=k)
    # the penalty moved the compiled run's means in, further than the surrogate alone did
    with torch.no_grad():
        penalized, plain = nets[1].mu(obs), nets[2].mu(obs)
    assert (plain.abs().mean() - penalized.abs().mean()).item() > 1e-3
