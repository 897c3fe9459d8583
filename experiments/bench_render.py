"""Benchmark of the numpy rasteriser (``fsnet.synth.render``) on a 640x480 NOCS-REAL frame.

Scene: an analytic textured table plane + 5 meshes of 2-3k triangles at 0.5-0.9 m. Reports ms per frame
for render alone, render + sensor effects, and a baseline in the same run: trimesh/embree ray casting of
the same scene (first hit per pixel ray, depth + instance only) with the plane as a 2-triangle mesh.
Single-threaded numpy is the intended setting (set OMP_NUM_THREADS=1 for a one-core figure).

    python experiments/bench_render.py [--repeats 20] [--seed 0]

The last line printed is the figure: render ms per frame.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

from fsnet.synth.render import Camera, Light, PlaneTexture, SceneObject, TablePlane, render
from fsnet.synth.sensor import DepthSensorConfig, apply_depth_effects


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(4, 4) world->camera transform of an OpenCV camera at eye looking at target (world y = up)."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # camera x right; y = z x x points down in the image
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


def build_scene(rng: np.random.Generator) -> tuple[list[trimesh.Trimesh], list[np.ndarray], TablePlane]:
    """Five meshes standing on a table (world y up) seen from 0.75 m, as meshes + model->camera poses."""
    c = trimesh.creation
    meshes = [
        c.capsule(height=0.12, radius=0.04, count=[36, 36]),
        c.torus(major_radius=0.06, minor_radius=0.02, major_sections=64, minor_sections=20),
        c.box(extents=(0.1, 0.08, 0.12)).subdivide().subdivide().subdivide().subdivide(),
        c.annulus(r_min=0.03, r_max=0.045, height=0.1, sections=64).subdivide(),
        c.uv_sphere(radius=0.05, count=[26, 26]),
    ]
    world_to_cam = look_at(np.array([0.0, 0.5, 0.55]), np.array([0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    spots = [(-0.16, 0.0), (0.0, 0.05), (0.15, -0.02), (-0.07, -0.12), (0.09, 0.13)]
    poses = []
    for mesh, (sx, sz) in zip(meshes, spots, strict=True):
        T = np.eye(4)
        ang = rng.uniform(0, 2 * np.pi)
        T[:3, :3] = trimesh.transformations.rotation_matrix(ang, [0, 1, 0])[:3, :3]
        T[:3, 3] = (sx, -mesh.bounds[0, 1], sz)  # resting on y = 0
        poses.append(world_to_cam @ T)
    plane = TablePlane.from_pose(world_to_cam, half_extent=(0.8, 0.6), texture=PlaneTexture.random(rng))
    return meshes, poses, plane


def raycast(meshes: list[trimesh.Trimesh], poses: list[np.ndarray], plane: TablePlane,
            cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Embree first-hit ray casting: depth (H, W) metres and instance (H, W) (-1 none, 0 plane)."""
    n, u = np.asarray(plane.normal), np.asarray(plane.axis_u)
    v, p0 = np.cross(n, u), np.asarray(plane.point)
    (hu, hv) = plane.half_extent
    corners = np.array([p0 + a * hu * u + b * hv * v for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    parts = [m.copy().apply_transform(p) for m, p in zip(meshes, poses, strict=True)]
    parts.append(trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False))
    ids = np.concatenate([np.full(len(m.faces), i + 1) for i, m in enumerate(parts[:-1])]
                         + [np.zeros(2, int)])
    scene = trimesh.util.concatenate(parts)
    dirs = cam.rays().reshape(-1, 3)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    loc, ray_idx, tri_idx = scene.ray.intersects_location(np.zeros_like(dirs), dirs, multiple_hits=False)
    depth = np.zeros(len(dirs))
    inst = np.full(len(dirs), -1)
    depth[ray_idx], inst[ray_idx] = loc[:, 2], ids[tri_idx]
    return depth.reshape(cam.height, cam.width), inst.reshape(cam.height, cam.width)


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """Median and minimum wall time (ms) of fn() over repeats calls after one warm-up, and its result.

    The minimum is the better estimate on a machine shared with other jobs.
    """
    out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times)), 1000.0 * float(np.min(times)), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    cam = Camera.nocs_real()
    meshes, poses, plane = build_scene(rng)
    colors = rng.uniform(40, 230, size=(len(meshes), 3))
    objects = [SceneObject.from_trimesh(m, i + 1, p, color=tuple(c))
               for i, (m, p, c) in enumerate(zip(meshes, poses, colors, strict=True))]
    light = Light.random(rng)
    cfg = DepthSensorConfig(blob_dropout=True)
    print(f"scene: {cam.width}x{cam.height}, plane ({plane.texture.kind}) + {len(meshes)} meshes with "
          f"{[len(m.faces) for m in meshes]} triangles")

    def effects():
        return apply_depth_effects(out.depth, out.normals, cam.K, np.random.default_rng(1), cfg)

    render_med, render_min, out = timed(lambda: render(objects, cam, plane, light), args.repeats)
    cull_med, cull_min, _ = timed(lambda: render(objects, cam, plane, light, cull_backfaces=True),
                                  args.repeats)
    fx_med, fx_min, _ = timed(effects, args.repeats)
    ray_med, ray_min, (ray_depth, ray_inst) = timed(lambda: raycast(meshes, poses, plane, cam),
                                                    max(args.repeats // 4, 3))

    both = (ray_depth > 0) & (out.depth > 0)
    err = np.abs(ray_depth - out.depth)[both]
    print(f"object pixels: {int((out.instance > 0).sum())}, surface pixels: {int(out.mask.sum())}")
    print(f"agreement with ray casting: {100 * np.mean(err < 1e-3):.3f} % of {both.sum()} pixels within "
          f"1 mm, instance mismatch {100 * np.mean(ray_inst[both] != out.instance[both]):.3f} %, "
          f"coverage differs on {int(((ray_depth > 0) != (out.depth > 0)).sum())} pixels")
    print("ms per frame               median     min")
    print(f"render (both sides)      {render_med:8.1f} {render_min:7.1f}")
    print(f"render (back-face culled){cull_med:8.1f} {cull_min:7.1f}")
    print(f"sensor effects           {fx_med:8.1f} {fx_min:7.1f}")
    print(f"render + effects         {render_med + fx_med:8.1f} {render_min + fx_min:7.1f}")
    print(f"embree ray casting       {ray_med:8.1f} {ray_min:7.1f}   (ray casting / render: "
          f"{ray_med / render_med:.1f}x median, {ray_min / render_min:.1f}x min)")
    print(f"render_ms_per_frame={render_med:.1f}")


if __name__ == "__main__":
    main()
