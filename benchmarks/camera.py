"""The chase camera's frames: milliseconds of CPU per frame at the recording's size, by the ground
plane's rendering grid (the MJCF's third plane size), side by side in this one run.

MuJoCo draws a plane as at most 200 x 200 quads of that spacing: at 1 m (the MJCF until this
benchmark) 80 000 triangles every frame, which a software renderer (EGL on Mesa's llvmpipe,
this machine) pays for in full. The frames of each grid are compared with the model's own:
the largest pixel difference (of 255) is printed beside the time.

    python benchmarks/camera.py [--frames 40] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import tasks  # noqa: E402
from dhp.evaluate.rollout import Camera  # noqa: E402


def frame_cost(physics, spacing: float, camera: Camera, frames: int) -> tuple[float, np.ndarray]:
    """CPU ms per frame (llvmpipe's threads included) with the ground's grid at ``spacing``, and
    one frame. The grid is built with the renderer's context, so each spacing gets its own."""
    m, d = physics.model.ptr, physics.data.ptr
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    kept = float(m.geom_size[ground, 2])
    m.geom_size[ground, 2] = spacing
    try:
        with mujoco.Renderer(m, camera.height, camera.width) as renderer:
            renderer.update_scene(d, camera=camera.name)
            image = renderer.render().copy()  # the first frame compiles the shaders
            t = time.process_time()
            for _ in range(frames):
                renderer.update_scene(d, camera=camera.name)
                renderer.render()
            return 1e3 * (time.process_time() - t) / frames, image
    finally:
        m.geom_size[ground, 2] = kept


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    camera = Camera()
    env = tasks.load(tasks.TRAINING_CURVES[9].name)
    env.reset()
    for _ in range(150):  # into the first turn: the road curves away in the frame
        env.step(np.array([0.01, 0.0]))
    physics = env.physics
    model_spacing = float(physics.model.geom_size[physics.model.name2id("ground", "geom"), 2])
    spacings = sorted({1.0, 50.0, model_spacing})
    best = {s: np.inf for s in spacings}
    images = {}
    for _ in range(args.repeats):  # in turns: a neighbour's load lands on every spacing alike
        for s in spacings:
            ms, images[s] = frame_cost(physics, s, camera, args.frames)
            best[s] = min(best[s], ms)
    print(f"chase camera {camera.width}x{camera.height}, {args.frames} frames, the fastest of {args.repeats} "
          f"rounds in turns; the model's grid: {model_spacing:g} m\n")
    print(f"{'grid spacing m':>15} {'CPU ms/frame':>13} {'vs 1 m':>7} {'max pixel diff':>15}")
    for s in spacings:
        diff = int(np.abs(images[s].astype(int) - images[model_spacing]).max())
        print(f"{s:15g} {best[s]:13.1f} {best[s] / best[1.0]:7.2f} {diff:15d}")


if __name__ == "__main__":
    main()
