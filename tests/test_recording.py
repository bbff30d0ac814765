"""--video and --record-rerun write real, readable recordings without changing results."""

from __future__ import annotations

from reactvla_bench.evaluate import RunConfig, evaluate


def test_video_per_episode(tmp_path):
    import imageio.v2 as imageio

    config = RunConfig(policy="scripted", env_id="RoboIMI-Transfer-v0",
                       out=str(tmp_path / "r.csv"), episodes=2, max_steps=40,
                       video_dir=str(tmp_path / "videos"), record_episodes=1,
                       env_kwargs={"render_size": (96, 128)})
    report = evaluate(config)
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert [v.name for v in videos] == ["RoboIMI-Transfer-v0_scripted_seed0.mp4"]
    reader = imageio.get_reader(videos[0])
    count = sum(1 for _ in reader)
    reader.close()
    assert count == 41  # the reset frame and one per step
    assert len(report.rows) == 2


def test_rerun_recording_has_every_stream(tmp_path):
    from rerun.chunk import RrdReader

    config = RunConfig(policy="scripted", env_id="RoboIMI-PegSocket-v0",
                       out=str(tmp_path / "r.csv"), episodes=1, max_steps=20,
                       rerun_dir=str(tmp_path / "rrd"), env_kwargs={"image_size": 32})
    plain = RunConfig(policy="scripted", env_id="RoboIMI-PegSocket-v0",
                      out=str(tmp_path / "plain.csv"), episodes=1, max_steps=20)
    recorded = evaluate(config).rows[0]
    assert recorded["cumulative_reward"] == evaluate(plain).rows[0]["cumulative_reward"]
    (path,) = (tmp_path / "rrd").glob("*.rrd")
    chunks = RrdReader(str(path)).stream().to_chunks()
    entities = {str(chunk.entity_path) for chunk in chunks}
    for entity in ("/cameras/top", "/cameras/left_wrist", "/cameras/right_wrist",
                   "/robot/state", "/robot/action", "/reward/step", "/policy/latency_ms",
                   "/reward/peg_contacts_pin"):
        assert entity in entities, sorted(entities)
    rows = sum(chunk.num_rows for chunk in chunks if str(chunk.entity_path) == "/robot/action")
    assert rows == 20


def test_video_bars_are_filled_to_their_fraction_and_labelled():
    import numpy as np

    from reactvla_bench.recording import BAR_HEIGHT, REWARD_COLOUR, TIME_COLOUR, overlay_bars

    frame = np.full((96, 300, 3), 90, np.uint8)
    out = overlay_bars(frame, reward=4.0, max_reward=5.0, step=150, horizon=200)
    assert out.shape == frame.shape
    assert np.array_equal(out[2 * BAR_HEIGHT:], frame[2 * BAR_HEIGHT:])
    # right of the labels: reward 4/5 fills 240 of 300 columns, steps 150/200 fill 225;
    # the rest of each bar is darkened
    reward_bar, time_bar = out[:BAR_HEIGHT, 150:], out[BAR_HEIGHT:2 * BAR_HEIGHT, 150:]
    assert (reward_bar[:, :90] == REWARD_COLOUR).all() and (reward_bar[:, 90:] < 60).all()
    assert (time_bar[:, :75] == TIME_COLOUR).all() and (time_bar[:, 75:] < 60).all()
    # each bar carries a white label
    for band in (out[:BAR_HEIGHT], out[BAR_HEIGHT:2 * BAR_HEIGHT]):
        assert (band.min(axis=-1) > 230).sum() > 20
