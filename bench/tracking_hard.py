"""Benchmark: the hard cases of issue 29, rendered here, each tracked by `analyze_video` over several seeds.

The simulator's robot (bright dot of radius 8 px on the dark body), 1280 x 720 at 60 fps, sensor noise σ 4, 10 px/mm.
Cases (the occluder and glints are painted with tests/tracking_scenes.py's area-integrated disks):
  every 7th frame missing   a PNG sequence with frame_000006.png, ... deleted, no sidecar, --fps 60
  40 % occluded             a body-coloured disk covers 40 % of the dot for frames 20-29 of 60
  JPEG quality 20, slow     MJPG at quality 20, 0.3 mm/s, 120 frames
  static glint crossed      a saturated spot (radius 3 px) fixed in the image, on the dot's path, 6 mm/s
  flickering glint          the renderer's body glint 13 px from the dot, in every other frame
Per case it prints: the speed error in units of the reported SE (median and largest |error| / SE over the seeds,
and the share within 2 SE), the largest position error of an accepted fix (px), the statuses of rejected frames,
frames measured with something masked, the frames reported missing, and the false-rejection rate (good frames
rejected / good frames; a good frame is one whose dot nothing covers or touches: outside the occluded frames,
the glint more than 4 px clear of the dot's edge). Verdicts: FAIL if a rejection rate exceeds 5 %, an accepted
fix is more than 0.5 px off, a covered frame is accepted, or fewer than 90 % of runs are within 2 SE.
Run: `python bench/tracking_hard.py [--seeds 5]`.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the test scenes' painting helpers

from tracking_scenes import _distance_for_overlap, _paint_disk, write_video  # noqa: E402

from labrig.analysis.tracking import TrackOptions, VideoAnalysis, analyze_video  # noqa: E402
from labrig.drivers.sim.scene import SceneRenderer, SceneStyle  # noqa: E402
from labrig.drivers.sim.synthvideo import pose_velocities, steady_poses, write_synthetic_video  # noqa: E402

FPS = 60.0
PX_PER_MM = 10.0
STYLE = SceneStyle(noise_sigma=4.0)
DOT_RADIUS = STYLE.dot_radius_px


@dataclass
class Run:
    """One tracked video: its analysis, the true poses, and which frames are good (nothing on the dot)."""

    analysis: VideoAnalysis
    poses: np.ndarray
    good: np.ndarray
    speed_mm_s: float


def render(poses: np.ndarray, style: SceneStyle) -> list[np.ndarray]:
    renderer = SceneRenderer(style)
    velocity = pose_velocities(poses, FPS)
    return [renderer.render(x, y, h, i / FPS, tuple(velocity[i])) for i, (x, y, h) in enumerate(poses)]


def painted(frame: np.ndarray, x: float, y: float, radius: float, level: float) -> np.ndarray:
    image = frame.astype(float)
    _paint_disk(image, x, y, radius, level)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def start(seed: int) -> tuple[float, float]:
    return 600.0 + 0.37 * seed, 360.0 + 0.61 * seed


def missing_frames(folder: Path, seed: int) -> Run:
    poses = steady_poses(68, FPS, 6.0, PX_PER_MM, start_px=start(seed))
    video = write_synthetic_video(folder / "seq", poses, FPS, STYLE.model_copy(update={"seed": seed}), "png-seq")
    Path(f"{video}.timestamps.csv").unlink()
    files = sorted(video.glob("*.png"))
    for number in range(6, len(files), 7):
        files[number].unlink()
    analysis = analyze_video(video, TrackOptions(px_per_mm=PX_PER_MM, fps=FPS))
    return Run(analysis, poses, np.ones(len(poses), bool), 6.0)


def occluded(folder: Path, seed: int) -> Run:
    poses = steady_poses(60, FPS, 3.0, PX_PER_MM, start_px=start(seed))
    frames = render(poses, STYLE.model_copy(update={"seed": seed}))
    distance, side = _distance_for_overlap(DOT_RADIUS, 10.0, 0.4), math.radians(47.0 * seed)
    good = np.ones(len(poses), bool)
    for i in range(20, 30):
        x, y, _ = poses[i]
        frames[i] = painted(frames[i], x + distance * math.cos(side), y + distance * math.sin(side), 10.0,
                            STYLE.body_level)
        good[i] = False
    video = write_video(folder / "occluded.avi", frames, FPS)
    return Run(analyze_video(video, TrackOptions(px_per_mm=PX_PER_MM)), poses, good, 3.0)


def jpeg_slow(folder: Path, seed: int) -> Run:
    poses = steady_poses(120, FPS, 0.3, PX_PER_MM, start_px=start(seed))
    video = write_video(folder / "q20.avi", render(poses, STYLE.model_copy(update={"seed": seed})), FPS,
                        mjpeg_quality=20)
    return Run(analyze_video(video, TrackOptions(px_per_mm=PX_PER_MM)), poses, np.ones(len(poses), bool), 0.3)


def static_glint(folder: Path, seed: int) -> Run:
    poses = steady_poses(80, FPS, 6.0, PX_PER_MM, start_px=start(seed))
    gx, gy = poses[0, 0] + 40.0, poses[0, 1] + 2.5 * (seed % 4)
    frames = [painted(f, gx, gy, 3.0, 255.0) for f in render(poses, STYLE.model_copy(update={"seed": seed}))]
    good = np.hypot(poses[:, 0] - gx, poses[:, 1] - gy) > DOT_RADIUS + 3.0 + 4.0
    video = write_video(folder / "static.avi", frames, FPS)
    return Run(analyze_video(video, TrackOptions(px_per_mm=PX_PER_MM)), poses, good, 6.0)


def flickering_glint(folder: Path, seed: int) -> Run:
    poses = steady_poses(60, FPS, 3.0, PX_PER_MM, start_px=start(seed))
    style = STYLE.model_copy(update={"seed": seed})
    plain, lit = render(poses, style), render(poses, style.model_copy(update={"glint": True,
                                                                               "glint_offset_px": (13.0, 0.0)}))
    frames = [lit[i] if i % 2 == 0 else plain[i] for i in range(len(poses))]
    video = write_video(folder / "flicker.avi", frames, FPS)
    # the glint's edge is 13 - 3 - 8 = 2 px from the dot's: measurable with it masked, so every frame is good
    return Run(analyze_video(video, TrackOptions(px_per_mm=PX_PER_MM)), poses, np.ones(len(poses), bool), 3.0)


CASES: dict[str, Callable[[Path, int], Run]] = {
    "every 7th frame missing, --fps 60": missing_frames,
    "40 % occluded, frames 20-29": occluded,
    "JPEG quality 20, 0.3 mm/s": jpeg_slow,
    "static glint crossed": static_glint,
    "flickering glint 13 px": flickering_glint,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    print(f"{args.seeds} seeds per case; 1280x720, 60 fps, dot radius {DOT_RADIUS:g} px, noise σ {STYLE.noise_sigma:g}")
    print(f"{'case':36s} {'|err|/SE med':>12s} {'max':>6s} {'≤2 SE':>6s} {'max px':>7s} {'false rej':>10s}  "
          "rejected (statuses), masked, missing")
    failed = False
    for name, case in CASES.items():
        ratios, worst_px, rejected, masked, missing = [], 0.0, Counter(), 0, 0
        good_total = good_rejected = bad_accepted = 0
        for seed in range(args.seeds):
            with tempfile.TemporaryDirectory() as tmp:
                run = case(Path(tmp), seed)
            track, summary = run.analysis.track, run.analysis.summary
            index = track["frame"].to_numpy()
            found = track["found"].to_numpy(bool)
            truth = run.poses[index]
            errors = np.hypot(track["x_px"].to_numpy() - truth[:, 0], track["y_px"].to_numpy() - truth[:, 1])
            worst_px = max(worst_px, float(np.nanmax(errors[found])) if found.any() else 0.0)
            good = run.good[index]
            good_total += int(good.sum())
            good_rejected += int((good & ~found).sum())
            bad_accepted += int((~good & found & (errors > 0.5)).sum())
            rejected.update(s for s in track["status"] if s not in ("ok", "reacquired"))
            masked += summary.frames_masked
            missing += summary.frames_missing_count
            if summary.speed_mm_s is None or not summary.speed_se_mm_s:
                ratios.append(math.inf)
            else:
                ratios.append(abs(summary.speed_mm_s - run.speed_mm_s) / summary.speed_se_mm_s)
        false_rate = good_rejected / max(1, good_total)
        within = float(np.mean(np.array(ratios) <= 2.0))
        verdict = false_rate > 0.05 or worst_px > 0.5 or bad_accepted > 0 or within < 0.9
        failed = failed or verdict
        statuses = ", ".join(f"{n} {s}" for s, n in sorted(rejected.items())) or "none"
        print(f"{name:36s} {np.median(ratios):12.2f} {max(ratios):6.2f} {100 * within:5.0f}% {worst_px:7.3f} "
              f"{100 * false_rate:9.1f}%  {statuses}; masked {masked}; missing {missing}"
              f"{'  FAIL' if verdict else ''}")
    print("verdict:", "FAIL" if failed else "PASS")


if __name__ == "__main__":
    main()
