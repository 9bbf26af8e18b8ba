"""Videos of a saved policy on a MuJoCo environment, rendered headless with MuJoCo's own renderer.

``render_rollout`` runs one episode of a policy in the JAX environment (the
same ``env.step`` the learner trained on), keeps the joint positions ``qpos``
of every step, and draws each with ``mujoco.Renderer`` on the environment's
C MuJoCo model. MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is
first imported: ``egl`` (GPU machines; also CPU machines with Mesa's EGL) or
``osmesa`` (software); ``experiments/evaluate.py`` sets ``egl`` unless the
variable is already set. Where no backend can open a context, or the
environment is not MuJoCo, ``RenderError`` says so in one line.

``.mp4`` needs imageio with its ffmpeg plugin (the ``video`` extra:
``pip install 'ris-jax[video]'``); ``.gif`` is written with Pillow.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["RenderError", "mujoco_model", "render_rollout", "rollout_qpos", "write_video"]

VIDEO_SUFFIXES = (".mp4", ".gif")


class RenderError(RuntimeError):
    """A video cannot be made here; the message is one line saying why and what would help."""


def mujoco_model(env: Any) -> Any:
    """The C ``mujoco.MjModel`` of a MuJoCo (brax/MJX) environment; ``RenderError`` for any other."""
    from ris_jax.envs.brax_adapter import BraxEnv

    if not isinstance(env, BraxEnv):
        raise RenderError(
            f"{env.name} is not a MuJoCo environment; videos are rendered for Humanoid and brax:NAME environments"
        )
    return env.brax_env.sys.mj_model


def _renderer(model: Any, width: int, height: int) -> Any:
    import mujoco

    backend = os.environ.get("MUJOCO_GL", "(unset: a window system)")
    try:
        return mujoco.Renderer(model, height=height, width=width)
    # mujoco and PyOpenGL raise many types when no OpenGL context can be made (no EGL/OSMesa library, no display).
    except Exception as err:  # noqa: BLE001
        detail = " ".join(str(err).split())[:160]
        raise RenderError(
            f"cannot render headless with MUJOCO_GL={backend} ({type(err).__name__}: {detail}); "
            "install EGL (a GPU driver or Mesa's libEGL) or OSMesa and set MUJOCO_GL=egl or MUJOCO_GL=osmesa"
        ) from None


def rollout_qpos(
    key: chex.PRNGKey, env: Any, env_params: Any, act: Callable[[chex.PRNGKey, jax.Array], jax.Array], steps: int
) -> tuple[np.ndarray, float, int]:
    """One episode of ``act`` for at most ``steps`` steps.

    Returns:
      ``(qpos [T + 1, nq], return, length)``: the joint positions after the reset
      and after each of the ``T = length`` steps until the episode ended
      (termination or time limit) or ``steps`` ran out; the undiscounted return.
    """
    reset_key, loop_key = jax.random.split(key)

    @jax.jit
    def run(reset_key, loop_key):
        obs, state = env.reset(reset_key, env_params)

        def step(carry, step_key):
            obs, state, done, total = carry
            act_key, env_key = jax.random.split(step_key)
            next_obs, next_state, reward, terminated, truncated, _ = env.step(
                env_key, state, act(act_key, obs), env_params
            )
            live = ~done
            total = total + jnp.where(live, reward, 0.0)
            return (next_obs, next_state, done | terminated | truncated, total), (next_state.pipeline_state.qpos, live)

        carry = (obs, state, jnp.zeros((), bool), jnp.zeros((), jnp.float32))
        (_, _, _, total), (qpos, live) = jax.lax.scan(step, carry, jax.random.split(loop_key, steps))
        return jnp.concatenate([state.pipeline_state.qpos[None], qpos]), live, total

    qpos, live, total = run(reset_key, loop_key)
    length = int(np.sum(np.asarray(live)))
    return np.asarray(qpos)[: length + 1], float(total), length


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """``frames`` (``[H, W, 3]`` uint8) as ``path``: ``.mp4`` through imageio's ffmpeg, ``.gif`` through Pillow."""
    path = Path(path)
    if path.suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(frame) for frame in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)
        return
    try:
        import imageio.v3 as iio
    except ImportError:
        raise RenderError(
            "writing .mp4 needs imageio and imageio-ffmpeg (pip install 'ris-jax[video]'); or write a .gif"
        ) from None
    iio.imwrite(path, np.stack(frames), fps=fps, codec="libx264", macro_block_size=1)


def render_rollout(
    path: str | Path,
    key: chex.PRNGKey,
    env: Any,
    env_params: Any,
    act: Callable[[chex.PRNGKey, jax.Array], jax.Array],
    *,
    steps: int = 1000,
    width: int = 480,
    height: int = 360,
) -> dict[str, Any]:
    """Render one episode of ``act`` on the MuJoCo environment ``env`` into ``path`` (``.mp4`` or ``.gif``).

    The renderer is opened before anything runs, so a machine that cannot render
    fails at once. The camera follows the model's first body. Returns
    ``{"path", "frames", "return", "length", "fps"}``; raises ``RenderError``.
    """
    import mujoco

    path = Path(path)
    if path.suffix not in VIDEO_SUFFIXES:
        raise RenderError(f"video path {str(path)!r} must end in one of {list(VIDEO_SUFFIXES)}")
    model = mujoco_model(env)
    renderer = _renderer(model, width, height)
    try:
        qpos, total, length = rollout_qpos(key, env, env_params, act, steps)
        data = mujoco.MjData(model)
        camera = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, camera)
        camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        camera.trackbodyid = 1 if model.nbody > 1 else 0
        frames = []
        for q in qpos:
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    fps = 1.0 / float(env.brax_env.dt)
    write_video(path, frames, fps)
    return {"path": str(path), "frames": len(frames), "return": total, "length": length, "fps": fps}
