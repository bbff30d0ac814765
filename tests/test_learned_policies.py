"""Every learned policy through the same path a user takes: collect demos, ``train`` a tiny
config (with a resume), ``run`` it in the harness, and get one clear error for an env it
was not trained for."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from reactvla_bench.evaluate import RunConfig, SetupError, evaluate  # noqa: E402
from reactvla_bench.harness import Timing  # noqa: E402

# policy -> (executed actions per call of the tiny config, policy kwargs to try as well)
LEARNED = {
    "reactvla": (8, {"inference_steps": 1}),
    "act": (10, {"temporal_ensemble_coeff": 0.01}),
    "diffusion": (4, {"sampler": "ddim", "inference_steps": 5}),
}


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from reactvla_bench.collect import collect

    path = tmp_path_factory.mktemp("demos") / "demos.hdf5"
    collect("RoboIMI-Transfer-v0", 2, path, env_kwargs={"max_episode_steps": 60,
                                                        "image_size": 32}, keep_failed=True,
            progress=False)
    return path


@pytest.fixture(scope="module")
def val_demos(tmp_path_factory):
    from reactvla_bench.collect import collect

    path = tmp_path_factory.mktemp("val") / "val.hdf5"
    collect("RoboIMI-Transfer-v0", 1, path, seed=500, keep_failed=True, progress=False,
            env_kwargs={"max_episode_steps": 60, "image_size": 32})
    return path


@pytest.mark.parametrize("policy", ["reactvla", "act", "diffusion"])
def test_validation_loss_and_snapshots_leave_training_unchanged(policy, demos, val_demos,
                                                               tmp_path):
    """Training with validation demos and snapshots gives the very weights of training
    without them; the log has a line per checkpoint with both losses; every snapshot loads,
    and recomputing a snapshot's validation loss gives the logged value."""
    from safetensors.torch import load_file

    from reactvla_bench.policies.common.datasets import load_demos
    from reactvla_bench.policies.common.training import read_log, validation_loss

    module = importlib.import_module(f"reactvla_bench.policies.{policy}.training")
    common = dict(config_name="tiny", steps=4, checkpoint_every=2, progress=False)
    plain = module.train([str(demos)], str(tmp_path / "plain"), **common)
    checked = module.train([str(demos)], str(tmp_path / "val"), val_data=[str(val_demos)],
                           snapshots=True, **common)
    for name in ("model.safetensors", "training/model.safetensors"):
        a, b = load_file(plain.checkpoint / name), load_file(checked.checkpoint / name)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    log = read_log(checked.checkpoint)
    assert [int(r["step"]) for r in log] == [2, 4]
    assert all(r["val_loss"] and r["train_loss"] for r in log)
    assert not any(r["val_loss"] for r in read_log(plain.checkpoint))
    losses = {int(r["step"]): float(r["val_loss"]) for r in log}
    assert checked.best_validation == min(losses.items(), key=lambda pair: pair[1])
    loader = importlib.import_module(f"reactvla_bench.policies.{policy}.checkpoint")
    snapshot = checked.checkpoint / "snapshots" / "step_000002"
    model, meta = loader.load_checkpoint(str(snapshot))
    assert meta["train_steps"] == 2 and meta["val_data"] == ["val.hdf5"]
    validation = load_demos([str(val_demos)], **module.RECIPE.samples(model.config))
    recomputed = validation_loss(model, validation, "cpu", model.config.batch_size)
    assert recomputed == pytest.approx(losses[2], rel=1e-4)
    # resuming a finished run adds nothing, not even a log line
    again = module.train([str(demos)], str(tmp_path / "val"), val_data=[str(val_demos)],
                         snapshots=True, resume=True, **common)
    assert again.steps == 0 and len(read_log(checked.checkpoint)) == 2


def check_ensemble_executor_is_acts_ensembling(checkpoint: str) -> None:
    """The ensemble executor at zero latency sends ACT's own temporal ensembling's actions."""
    import gymnasium as gym

    from reactvla_bench.harness import run_episode
    from reactvla_bench.registry import make_policy

    class Recording(gym.Wrapper):
        def reset(self, **kwargs):
            self.actions = []
            return self.env.reset(**kwargs)

        def step(self, action):
            self.actions.append(np.array(action))
            return self.env.step(action)

    sent = []
    for kwargs, timing in (({"temporal_ensemble_coeff": 0.01}, Timing()),
                           ({}, Timing(executor="ensemble", latency="ms:0"))):
        model = make_policy("act", checkpoint=checkpoint, **kwargs)
        env = Recording(gym.make("RoboIMI-Transfer-v0", max_episode_steps=15, **model.env_kwargs))
        assert not run_episode(env, model, "RoboIMI-Transfer-v0", 0, timing).error
        sent.append(np.stack(env.actions))
        env.close()
    np.testing.assert_allclose(sent[1], sent[0], rtol=0, atol=1e-6)
    assert np.abs(np.diff(sent[0], axis=0)).max() > 0  # the actions move: not a trivial match


def check_unguided_is_plain(policy: str, checkpoint: str) -> None:
    """With no guidance (beta 0) guided inference is the plain sampler: the same chunk from
    the same noise; with guidance towards a far-off prefix it is another."""
    import gymnasium as gym

    from reactvla_bench.registry import make_policy

    model = make_policy(policy, checkpoint=checkpoint)
    env = gym.make("RoboIMI-Transfer-v0", **model.env_kwargs)
    obs, _ = env.reset(seed=0)
    env.close()
    prefix = np.full((3, 16), 0.5, np.float32)
    weights = np.ones(3, np.float32)
    chunks = []
    for beta in (None, 0.0, 5.0):
        model.generator.manual_seed(0)
        model.history.clear()
        chunks.append(model.infer(obs) if beta is None else
                      model.infer_guided(obs, prefix, weights, beta))
    np.testing.assert_allclose(chunks[1], chunks[0], rtol=0, atol=1e-5)
    assert np.abs(chunks[2] - chunks[0]).max() > 1e-3


@pytest.mark.parametrize("policy", list(LEARNED))
def test_policy_trains_and_runs_in_the_harness(policy, demos, tmp_path):
    train = importlib.import_module(f"reactvla_bench.policies.{policy}.training").train
    result = train([str(demos)], str(tmp_path / "ck"), config_name="tiny", steps=3,
                   checkpoint_every=2, progress=False)
    assert (result.checkpoint / "model.safetensors").is_file()
    assert np.isfinite(result.final_loss)
    # Resuming continues from the saved step.
    resumed = train([str(demos)], str(tmp_path / "ck"), config_name="tiny", steps=5,
                    resume=True, progress=False)
    assert resumed.steps == 2
    per_call, kwargs = LEARNED[policy]
    config = RunConfig(policy=policy, checkpoint=str(result.checkpoint),
                       env_id="RoboIMI-Transfer-v0", out=str(tmp_path / "r.csv"), episodes=2,
                       max_steps=20)
    rows = evaluate(config).rows
    assert len(rows) == 2 and all(row["error"] == "" for row in rows)
    assert rows[0]["inference_calls"] == str(-(-20 // per_call))
    assert int(rows[0]["policy_params"]) > 0
    # The same seed and checkpoint give the same episode (seeded noise).
    again = evaluate(RunConfig(**{**config.__dict__, "out": str(tmp_path / "again.csv")}))
    assert rows[0]["cumulative_reward"] == again.rows[0]["cumulative_reward"]
    other = evaluate(RunConfig(**{**config.__dict__, "out": str(tmp_path / "kw.csv"),
                                  "episodes": 1, "policy_kwargs": kwargs})).rows
    assert other[0]["error"] == ""
    if policy == "act":  # temporal ensembling queries every step
        assert other[0]["inference_calls"] == "20"
        check_ensemble_executor_is_acts_ensembling(str(result.checkpoint))
    # Real-time chunking: the flow and diffusion policies take it, ACT is refused.
    rtc = RunConfig(**{**config.__dict__, "out": str(tmp_path / "rtc.csv"), "episodes": 1,
                       "timing": Timing(executor="rtc:horizon=2", latency="steps:1")})
    if policy == "act":
        with pytest.raises(SetupError, match="needs a policy with infer_guided"):
            evaluate(rtc)
    else:
        guided = evaluate(rtc).rows[0]
        assert guided["error"] == "" and guided["executor"] == "rtc:horizon=2"
        check_unguided_is_plain(policy, str(result.checkpoint))
    # A checkpoint trained for other spaces is one clear error, before any episode.
    with pytest.raises(SetupError, match="does not fit"):
        evaluate(RunConfig(policy=policy, checkpoint=str(result.checkpoint),
                           env_id="RoboIMI-PegSocket-v0", out=str(tmp_path / "x.csv"),
                           episodes=1, env_kwargs={"obs_mode": "state"}))


def test_samples_windows_padding_and_dropped_ends(demos):
    import h5py

    from reactvla_bench.policies.common.datasets import load_demos

    with h5py.File(demos) as file:
        lengths = [file[f"data/demo_{i}/actions"].shape[0] for i in range(len(file["data"]))]
    single = load_demos([demos], horizon=16)
    windows = load_demos([demos], horizon=16, n_obs=2, drop_last=7)
    assert len(single) == sum(lengths)
    assert len(windows) == sum(lengths) - 7 * len(lengths)
    first = windows.batch(torch.tensor([0]))
    # the first sample repeats step 0 for the step before it, in observations and actions
    assert torch.equal(first["state"][0, 0], first["state"][0, 1])
    assert first["action_is_pad"][0, 0] and not first["action_is_pad"][0, 1:].any()
    torch.testing.assert_close(first["actions"][0, 1:], single.actions[:15])
    # the last sample of the first demo runs past its end: the last action repeats, padded
    end = lengths[0] - 1 - 7
    last = windows.batch(torch.tensor([end]))
    assert last["action_is_pad"][0].sum() == 16 - (lengths[0] - end + 1)
    torch.testing.assert_close(last["actions"][0, -1], single.actions[lengths[0] - 1])


def test_the_observation_history_is_of_consecutive_steps(demos, tmp_path):
    from reactvla_bench.policies.diffusion.policy import DiffusionPolicy
    from reactvla_bench.policies.diffusion.training import train

    train([str(demos)], str(tmp_path / "ck"), config_name="tiny", steps=1, progress=False)
    policy = DiffusionPolicy(str(tmp_path / "ck"))
    obs = [{"state": np.full(16, float(i), np.float32),
            "images": {c: np.zeros((32, 32, 3), np.uint8) for c in policy.config.cameras}}
           for i in range(4)]
    for o in obs[:3]:  # the harness shows every observation...
        policy.observe(o)
    batch = policy.batch(obs[2])  # ...and then asks about the newest one
    assert batch["state"][0, :, 0].tolist() == [1.0, 2.0]
    assert policy.batch(obs[3])["state"][0, :, 0].tolist() == [2.0, 3.0]  # infer alone
    policy.history.clear()
    assert policy.batch(obs[0])["state"][0, :, 0].tolist() == [0.0, 0.0]  # episode start


def test_the_harness_shows_a_policy_every_observation():
    import gymnasium as gym

    from reactvla_bench.harness import Timing, run_episode

    class Watcher:
        required_obs = ("state",)

        def __init__(self):
            self.seen, self.asked = [], []

        def reset(self, task):
            self.seen.clear()

        def observe(self, obs):
            self.seen.append(obs["state"].copy())

        def infer(self, obs):
            self.asked.append(len(self.seen))
            np.testing.assert_array_equal(obs["state"], self.seen[-1])
            return np.zeros((5, 16), np.float32) + obs["state"][None]

    env = gym.make("RoboIMI-Transfer-v0", obs_mode="state", max_episode_steps=12)
    watcher = Watcher()
    outcome = run_episode(env, watcher, "RoboIMI-Transfer-v0", seed=0, timing=Timing())
    env.close()
    assert not outcome.error
    assert len(watcher.seen) == 12  # the reset observation and one after each step but the last
    assert watcher.asked == [1, 6, 11]  # infer every 5 steps, each after observe


# the low-dimensional configurations at the tiny sizes
STATE_TINY = {
    "reactvla": {"d_model": 32, "n_blocks": 1, "n_heads": 2, "n_kv_heads": 2,
                 "ffn_hidden": 64, "text_width": 32, "batch_size": 4},
    "act": {"d_model": 32, "n_heads": 2, "ffn_hidden": 64, "n_encoder_layers": 1,
            "n_vae_encoder_layers": 1, "latent_dim": 4, "chunk_size": 10,
            "n_action_steps": 10, "batch_size": 4},
    "diffusion": {"down_dims": (16, 32), "step_embed_dim": 16, "n_groups": 4,
                  "train_timesteps": 20, "inference_steps": 5, "horizon": 8,
                  "n_action_steps": 4, "drop_last": 3, "batch_size": 4},
}


@pytest.mark.parametrize("policy", list(STATE_TINY))
def test_each_policy_has_a_low_dimensional_variant(policy, demos, tmp_path):
    """The ``state`` configuration: joint state and object poses, no camera, trained and run
    on an env that renders nothing (obs_mode=state); its object-pose input matters."""
    module = importlib.import_module(f"reactvla_bench.policies.{policy}.training")
    result = module.train([str(demos)], str(tmp_path / "ck"), config_name="state", steps=2,
                          checkpoint_every=2, progress=False, **STATE_TINY[policy])
    loader = importlib.import_module(f"reactvla_bench.policies.{policy}.checkpoint")
    model, _ = loader.load_checkpoint(str(result.checkpoint))
    assert model.config.use_env_state and not model.config.cameras
    assert model.config.env_state_dim > 0
    rows = evaluate(RunConfig(policy=policy, checkpoint=str(result.checkpoint),
                              env_id="RoboIMI-Transfer-v0", out=str(tmp_path / "r.csv"),
                              episodes=1, max_steps=12,
                              env_kwargs={"obs_mode": "state"})).rows
    assert rows[0]["error"] == "" and int(rows[0]["steps"]) == 12
    # the row says how far its checkpoint trained: the whole (2-step) budget, no rule
    assert rows[0]["training"].startswith("2 steps, ")
    assert rows[0]["training"].endswith("the last step of its 2-step budget: convergence "
                                        "not judged by a rule, NOT shown to have converged")
    # the object poses reach the action: other poses, another chunk (same noise)
    from reactvla_bench.policies.common.datasets import load_demos

    data = load_demos([str(demos)], **module.RECIPE.samples(model.config))
    batch = data.batch(torch.arange(2))
    moved = {**batch, "env_state": batch["env_state"] + 0.5}
    model.eval()
    if policy == "act":
        first, second = model.generate(batch), model.generate(moved)
    else:
        noise = torch.randn(2, model.config.horizon, model.config.action_dim)
        first = model.generate(batch, noise=noise)
        second = model.generate(moved, noise=noise)
    assert not torch.allclose(first, second)
