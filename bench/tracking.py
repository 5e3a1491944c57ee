"""Benchmark: decode-only vs decode + track throughput on 1280x720 synthetic videos, plus tracking accuracy.

Writes a >= 600-frame MJPG AVI and raw AVI of a robot moving with noise and motion blur into a temporary
folder, then times (best of several interleaved runs, warm page cache):
  decode only      — iterate `open_video` (the same reader the tracker uses)
  decode + track   — `analyze_video` (reader on its own thread, tracker, calibration, kinematics)
and prints frames/s side by side with their ratio (wall time: the throughput goal; and CPU time, what tracking
costs in all), the tracker's own cost per frame, and the RMS error against the sub-pixel ground truth.
The throughput verdict uses the median over rounds of each round's ratio (decode-only and decode + track run
back to back, each repeated to last at least 0.5 s), which this machine's drifting speed disturbs less than
the ratio of the two best times.
Run: `python bench/tracking.py [--frames 600] [--repeats 9]`.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from labrig.analysis.tracking import DotTracker, TrackOptions, analyze_video
from labrig.analysis.video import open_video
from labrig.drivers.sim.scene import SceneRenderer, SceneStyle
from labrig.drivers.sim.synthvideo import poses_from_speed, write_synthetic_video

FPS = 60.0
PX_PER_MM = 10.0
STYLE = SceneStyle(noise_sigma=10.0, blur_px=6.0, defocus_px=1.0, glint=True, illumination_drift_per_s=0.1)


THROUGHPUT_GOALS = {"MJPG": 0.95, "raw": 0.9}  # decode+track over decode-only frames/s (issue 11)
ROUND_S = 0.5  # each timing repeats its pass until it lasts about this long
SPEED_MM_S = 10.0  # 600 frames at 60 fps cross 1000 px of the field at 10 px/mm


def benchmark_poses(frames: int) -> np.ndarray:
    """A robot crossing the field at a steady speed, heading 10 degrees down the image."""
    speed = SPEED_MM_S * 600 / frames
    return poses_from_speed(speed, frames, FPS, PX_PER_MM, start_px=(140.0, 260.0), heading_rad=math.radians(10))


def decode_only(path: Path) -> int:
    """Read every frame through the reader; returns the count so the work cannot be skipped."""
    count = 0
    with open_video(path) as source:
        for _, _, frame in source:
            count += int(frame[0, 0] >= 0)
    return count


def timed(action, passes: int = 1) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """(wall, CPU) seconds per call of `action`, called `passes` times; CPU time is less disturbed by other work
    on a shared machine."""
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(passes):
        action()
    return (time.perf_counter() - wall) / passes, (time.process_time() - cpu) / passes


def tracker_cost_ms(frames: int) -> float:
    """Median cost of DotTracker.update on frames already in memory (decode excluded)."""
    renderer = SceneRenderer(STYLE)
    poses = benchmark_poses(frames)
    images = [renderer.render(x, y, h, i / FPS) for i, (x, y, h) in enumerate(poses[:200])]
    tracker = DotTracker(TrackOptions(px_per_mm=PX_PER_MM))
    costs = []
    for image in images:
        start = time.perf_counter()
        tracker.update(image)
        costs.append(time.perf_counter() - start)
    return 1e3 * float(np.median(costs[1:]))


COVERAGE_SCENES = {
    "clean raw": (SceneStyle(width=320, height=240, noise_sigma=2.0), 2.0, "raw"),
    "MJPG slow": (SceneStyle(width=320, height=240, noise_sigma=2.0), 0.05, "MJPG"),
    "noise+blur MJPG": (SceneStyle(width=320, height=240, noise_sigma=6.0, blur_px=4.0), 5.0, "MJPG"),
    "glint raw": (SceneStyle(width=320, height=240, noise_sigma=4.0, glint=True, glint_offset_px=(14.0, 0.0)), 2.0,
                  "raw"),
}


def coverage(runs: int, folder: Path) -> None:
    """Per scene over `runs` videos with fresh noise and start phase: RMS and mean error, and SE coverage."""
    print(f"\naccuracy and speed SE over {runs} runs per scene (90 frames, 320x240, 10 px/mm)")
    print(f"{'scene':16s} {'RMS px':>7s} {'bias x px':>9s} {'bias y px':>9s} {'|err|<=2SE':>10s} {'median SE':>10s}")
    for name, (style, speed, codec) in COVERAGE_SCENES.items():
        errors, hits, ses = [], [], []
        for run in range(runs):
            poses = poses_from_speed(speed, 90, FPS, PX_PER_MM, start_px=(100.0 + 0.37 * run, 118.0 + 0.61 * run))
            path = write_synthetic_video(folder / f"cov_{run}.avi", poses, FPS,
                                         style.model_copy(update={"seed": run}), codec)
            analysis = analyze_video(path, TrackOptions(px_per_mm=PX_PER_MM, forward="+x"))
            track, summary = analysis.track, analysis.summary
            found = track["found"].to_numpy()
            errors.append(np.column_stack([track["x_px"] - poses[:, 0], track["y_px"] - poses[:, 1]])[found])
            hits.append(abs(summary.speed_mm_s - speed) <= 2 * summary.speed_se_mm_s)
            ses.append(summary.speed_se_mm_s)
        err = np.concatenate(errors)
        rms = math.sqrt(float(np.mean(np.sum(err ** 2, axis=1))))
        print(f"{name:16s} {rms:7.4f} {err[:, 0].mean():+9.4f} {err[:, 1].mean():+9.4f} "
              f"{100 * np.mean(hits):9.0f}% {np.median(ses):10.2g}")


def phase_bias(jpeg_quality: int | None, repeats: int = 12) -> float:
    """Largest |mean error| (px, x or y) of a resting dot over 10 sub-pixel phases: the pixel-locking bias."""
    import cv2

    renderer = SceneRenderer(SceneStyle(width=320, height=240, noise_sigma=2.0))
    worst = 0.0
    for phase in np.linspace(0.0, 1.0, 11)[:-1]:
        x, y = 150.0 + phase, 120.0 + (phase + 0.37) % 1.0
        tracker = DotTracker(TrackOptions())
        xs, ys = [], []
        for _ in range(repeats):
            frame = renderer.render(x, y)
            if jpeg_quality is not None:
                frame = cv2.imdecode(cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])[1],
                                     cv2.IMREAD_GRAYSCALE)
            fix = tracker.update(frame)
            xs.append(fix.x)
            ys.append(fix.y)
        worst = max(worst, abs(float(np.nanmean(xs)) - x), abs(float(np.nanmean(ys)) - y))
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--runs", type=int, default=20, help="videos per scene for the SE coverage")
    args = parser.parse_args()
    if args.frames < 600:
        parser.error("the benchmark needs at least 600 frames")
    poses = benchmark_poses(args.frames)
    options = TrackOptions(px_per_mm=PX_PER_MM, forward=10.0)
    print(f"{args.frames} frames 1280x720, noise {STYLE.noise_sigma:g}, blur {STYLE.blur_px:g} px, glint, drift; "
          f"{args.repeats} rounds (best of them in the table)")
    print(f"{'video':10s} {'MB':>6s} {'decode fps':>11s} {'decode+track fps':>17s} {'ratio':>6s} {'CPU ratio':>9s} "
          f"{'found':>8s} {'RMS px':>7s} {'speed err %':>11s}")
    ratios: dict[str, tuple[float, float, float, float]] = {}  # best-of, per-round median, min, max
    with tempfile.TemporaryDirectory(prefix="labrig-bench-") as folder:
        for codec in ("MJPG", "raw"):
            path = write_synthetic_video(Path(folder) / f"bench_{codec}.avi", poses, FPS, STYLE, codec)
            decode_only(path)  # warm the page cache and the kernel cache
            analysis = analyze_video(path, options)
            # passes per timing, so that one lasts at least ROUND_S: a 0.1-s timing is at the mercy of moments
            passes = max(1, math.ceil(ROUND_S / timed(lambda path=path: decode_only(path))[0]))
            decode_runs, track_runs = [], []
            for _ in range(args.repeats):  # interleave so background load hits both alike
                decode_runs.append(timed(lambda path=path: decode_only(path), passes))
                track_runs.append(timed(lambda path=path: analyze_video(path, options), passes))
            decode_s, track_s = min(r[0] for r in decode_runs), min(r[0] for r in track_runs)
            cpu_ratio = min(r[1] for r in decode_runs) / min(r[1] for r in track_runs)
            track = analysis.track
            found = track["found"].to_numpy()
            error = np.hypot(track["x_px"] - poses[:, 0], track["y_px"] - poses[:, 1])[found]
            truth = SPEED_MM_S * 600 / args.frames
            speed_error = 100 * (analysis.summary.speed_mm_s - truth) / truth
            ratio = decode_s / track_s
            paired = sorted(d[0] / t[0] for d, t in zip(decode_runs, track_runs))
            ratios[codec] = (ratio, float(np.median(paired)), paired[0], paired[-1])
            print(f"{codec:10s} {path.stat().st_size / 1e6:6.0f} {args.frames / decode_s:11.0f} "
                  f"{args.frames / track_s:17.0f} {ratio:6.2f} {cpu_ratio:9.2f} {found.sum():4d}/{len(found):<4d}"
                  f"{math.sqrt(float(np.mean(error ** 2))):7.3f} {speed_error:11.3f}")
        for codec, (best, median, low, high) in ratios.items():
            goal = THROUGHPUT_GOALS[codec]
            print(f"{codec} decode+track / decode-only throughput: best {best:.2f}; per round {median:.3f} median "
                  f"({low:.2f}-{high:.2f}), goal >= {goal}: {'PASS' if median >= goal else 'FAIL'}")
        print("(tracking runs beside decoding on a second core; the CPU ratio is what it costs on one)")
        coverage(args.runs, Path(folder))
    print(f"tracker alone (frames in memory): {tracker_cost_ms(args.frames):.3f} ms/frame median")
    print(f"pixel-locking bias (max |mean error| over 10 sub-pixel phases, 12 frames each, noise 2): "
          f"clean {phase_bias(None):.4f} px (limit 0.01), JPEG q90 {phase_bias(90):.4f} px (limit 0.03)")


if __name__ == "__main__":
    main()
