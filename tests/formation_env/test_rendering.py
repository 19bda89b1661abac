"""Rendering: rgb_array frames through every shell, videos, and the optional extra.

Everything draws offscreen; "human" mode is opened only in a subprocess without a
display, as a headless check (Gymnasium's check_env renders every mode) opens it.
"""

import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pygame")

import formation_env  # noqa: E402
from formation_env.rendering import Renderer, save_video  # noqa: E402
from formation_env.rollout import record_episode  # noqa: E402

SIZE = 600


def _assert_frame(frame, size=SIZE):
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (size, size, 3)
    assert frame.dtype == np.uint8
    colours = np.unique(frame.reshape(-1, 3), axis=0)
    assert len(colours) > 20, "a frame should hold background, robots, circles and text"


def _changed_pixels(a, b):
    return int(np.any(a != b, axis=-1).sum())


def _forward(agents):
    # Every front point moves at u_max along +x, so every robot visibly moves.
    return {agent: np.array([1.0, 0.0], dtype=np.float32) for agent in agents}


def test_parallel_env_frames_show_moving_robots():
    env = formation_env.parallel_env(scenario="triangle", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    _assert_frame(first)
    renderer = env._renderer
    for i, colour in enumerate(renderer.body_colours):
        assert np.all(first == colour, axis=-1).sum() > 20, f"robot_{i} is not visible"
    for _ in range(50):
        env.step(_forward(env.agents))
    moved = env.render()
    _assert_frame(moved)
    assert _changed_pixels(first, moved) > 500
    env.close()
    env.close()  # closing twice is fine


def test_gym_make_rgb_array():
    env = gym.make(
        "formation_env/Formation-v0", scenario="square", render_mode="rgb_array"
    )
    env.reset(seed=1)
    first = env.render()
    _assert_frame(first)
    for _ in range(50):
        env.step(np.tile([0.0, 1.0], 4).astype(np.float32))
    assert _changed_pixels(first, env.render()) > 500
    env.close()
    env.close()


def test_aec_env_rgb_array():
    env = formation_env.env(scenario="pair", render_mode="rgb_array")
    env.reset(seed=2)
    first = env.render()
    _assert_frame(first)
    for _ in range(2 * 40):  # 40 physics steps: each robot acts once per step
        env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert _changed_pixels(first, env.render()) > 500
    env.close()
    env.close()


def test_render_without_mode_warns_and_returns_none():
    env = formation_env.parallel_env(scenario="triangle")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()


def test_robots_far_away_stay_in_frame():
    env = formation_env.parallel_env(n_agents=3, render_mode="rgb_array")
    poses = np.array([[50.0, 50.0, 0.0], [53.0, 50.0, 1.0], [50.0, 48.0, -2.0]])
    env.reset(seed=0, options={"initial_state": poses})
    frame = env.render()
    for i, colour in enumerate(env._renderer.body_colours):
        assert np.all(frame == colour, axis=-1).any(), f"robot_{i} left the frame"
    env.close()


def test_point_robots_and_unicycle_action_type_render():
    for kwargs in ({"dynamics": "point"}, {"action_type": "unicycle"}):
        env = formation_env.parallel_env(n_agents=4, render_mode="rgb_array", **kwargs)
        env.reset(seed=3)
        _assert_frame(env.render())
        env.close()


def test_renderer_direct_use_and_errors():
    task = formation_env.parallel_env(n_agents=12).task
    renderer = Renderer(task, "rgb_array", size=320)
    rng = np.random.default_rng(0)
    poses = np.column_stack(
        (rng.uniform(-1, 1, (12, 2)), rng.uniform(-np.pi, np.pi, 12))
    )
    _assert_frame(renderer.draw(poses, 0.0), size=320)
    _assert_frame(renderer.draw(poses + [0.01, 0.0, 0.0], 0.01), size=320)
    renderer.reset()
    with pytest.raises(ValueError, match="poses must have shape"):
        renderer.draw(poses[:3], 0.0)
    renderer.close()
    renderer.close()
    with pytest.raises(RuntimeError, match="closed"):
        renderer.draw(poses, 0.0)
    with pytest.raises(ValueError, match="render_mode"):
        Renderer(task, "ansi")


def test_missing_pygame_raises_dependency_not_installed(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)
    monkeypatch.setitem(sys.modules, "pygame.gfxdraw", None)
    task = formation_env.parallel_env(n_agents=3).task
    with pytest.raises(
        gym.error.DependencyNotInstalled, match=r"formation-env\[render\]"
    ):
        Renderer(task, "rgb_array")


def test_rendering_module_import_does_not_load_pygame():
    code = (
        "import sys, formation_env, formation_env.rendering;"
        "print('pygame' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"


def _headless_env() -> dict[str, str]:
    """This process's environment as a machine without any display has it."""
    env = dict(os.environ)
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER", "XDG_RUNTIME_DIR"):
        env.pop(name, None)
    return env


def test_human_mode_without_a_display_prints_nothing():
    # SDL's Wayland probe printed "XDG_RUNTIME_DIR is invalid" to stderr (from C, so
    # only a subprocess sees it) when human mode was opened on a headless machine.
    code = (
        "import formation_env\n"
        "env = formation_env.parallel_env(scenario='pair', render_mode='human')\n"
        "env.reset(seed=0)\n"
        "env.step({a: [0.5, 0.0] for a in env.agents})\n"
        "env.render()\n"
        "import pygame\n"
        "print(pygame.display.get_driver())\n"
        "env.close()\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env=_headless_env(),
        timeout=300,
    )
    assert out.stdout.strip().splitlines()[-1] == "dummy"
    assert out.stderr == "", out.stderr


def test_a_display_or_the_users_driver_is_left_alone():
    code = (
        "import formation_env.rendering as r, os\n"
        "r._import_pygame('human')\n"
        "print(os.environ.get('SDL_VIDEODRIVER'))\n"
    )
    cases = (({"DISPLAY": ":99"}, "None"), ({"SDL_VIDEODRIVER": "x11"}, "x11"))
    for extra, expected in cases:
        out = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            check=True,
            env={**_headless_env(), **extra},
            timeout=300,
        )
        assert out.stdout.strip() == expected, extra


def _frames(count=6, size=64):
    frames = []
    for k in range(count):
        frame = np.full((size, size, 3), 250, dtype=np.uint8)
        frame[10:30, 5 + 5 * k : 25 + 5 * k] = (31, 119, 180)
        frames.append(frame)
    return frames


def test_save_video_gif_is_readable(tmp_path):
    from PIL import Image

    frames = _frames()
    path = save_video(frames, tmp_path / "sub" / "clip.gif", fps=25)
    assert path.exists()
    with Image.open(path) as gif:
        assert gif.size == (64, 64)
        assert gif.n_frames == len(frames)
        assert gif.info["duration"] == 40
        gif.seek(3)
        back = np.asarray(gif.convert("RGB"))
    assert _changed_pixels(back, frames[3]) == 0


def test_save_video_mp4(tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    frames = _frames(count=10, size=63)  # odd size: padded to even for H.264
    path = save_video(frames, tmp_path / "clip.mp4", fps=25)
    # Closed while ffmpeg still streams: imageio-ffmpeg closes its pipes then, but
    # leaves them to the garbage collector (a ResourceWarning) once ffmpeg has exited.
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    reader.close()
    assert tuple(meta["size"]) == (64, 64)
    count, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    assert count == len(frames)


def test_save_video_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="at least one frame"):
        save_video([], tmp_path / "a.gif", fps=10)
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        save_video(_frames(), tmp_path / "a.avi", fps=10)
    with pytest.raises(ValueError, match="frame 1"):
        save_video(
            [_frames()[0], np.zeros((8, 8, 3), np.uint8)], tmp_path / "a.gif", fps=10
        )
    with pytest.raises(ValueError, match="fps"):
        save_video(_frames(), tmp_path / "a.gif", fps=0)


class _TowardsSlots:
    """Drive every front point along its observed formation error."""

    def __init__(self, env):
        self.sl = env.task.layout.slices["formation_error"]

    def act(self, observations):
        return {
            agent: np.clip(10.0 * obs[self.sl], -1.0, 1.0)
            for agent, obs in observations.items()
        }


def test_record_episode_writes_gif(tmp_path):
    from PIL import Image

    path = record_episode(
        {"scenario": "triangle"},
        _TowardsSlots,
        tmp_path / "episode.gif",
        seed=0,
        max_steps=40,
    )
    with Image.open(path) as gif:
        # The reset's frame plus every 4th of 40 steps (25 fps real time, dt = 0.01 s).
        assert gif.n_frames == 11
        assert gif.info["duration"] == 40
        assert gif.size == (SIZE, SIZE)
    with pytest.raises(ValueError, match="render_mode"):
        record_episode(
            {"render_mode": "human"},
            _TowardsSlots,
            tmp_path / "x.gif",
            seed=0,
            max_steps=1,
        )


def test_record_episode_stops_when_episode_ends(tmp_path):
    from PIL import Image

    class Forward:
        def act(self, observations):
            return _forward(observations)

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # fps 20 is exact in GIF: no warning expected
        path = record_episode(
            {"scenario": "pair", "max_cycles": 12},
            Forward(),
            tmp_path / "p.gif",
            seed=1,
            every=5,
        )
    with Image.open(path) as gif:
        assert gif.n_frames == 4  # reset, steps 5 and 10, and the last step (12)
        assert gif.info["duration"] == 50
