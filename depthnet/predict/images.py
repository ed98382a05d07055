"""``depthnet predict``: depth maps, colour maps and point clouds for images, folders and videos.

    depthnet predict --model model.onnx --input photos/ --out depth/ --format png16,color,ply

Per input image ``a/b/name.jpg`` (the input folder's structure mirrored under ``--out``):

* ``png16``: ``name.depth.png``, 16-bit millimetres (the NYU Depth V2 / BTS convention of
  `depthnet.camera.depth_to_mm_uint16`; 0 = invalid);
* ``npy``: ``name.depth.npy``, float32 metres as `depthnet.api.DepthEstimator.predict` returns them;
* ``color``: ``name.color.png``, the depth coloured over 0..max-depth metres with a colour bar
  and its range (OpenCV);
* ``ply``: ``name.ply``, the binary coloured point cloud of the valid pixels
  (`depthnet.predict.pointcloud`), from ``--intrinsics`` / ``--hfov`` or the default intrinsics.

A video gives ``name.depth.mp4`` (the coloured depth with its colour bar; ``name.depth.mp4v.mp4``
where the OpenCV build has no H.264 encoder) and, with
``--video-frames``, the per-frame files under ``name/`` (``name_000000.depth.png`` ...).
``--max-depth M``: colour range 0..M, and deeper pixels are invalid in the PNG and the point
cloud (the ``.npy`` keeps the network's depth). Unreadable inputs are skipped and listed; the
exit status is 0 when at least one input was processed, 1 when none could be, 2 for bad
arguments (every option is checked, and an ``--input`` matching no file refused, before any
file is written). Torch-free with an ONNX model.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from depthnet.api import ImageError, load, read_image
from depthnet.camera import depth_to_mm_uint16
from depthnet.errors import ModelInputError, ProviderUnavailableError, error_line
from depthnet.predict.pointcloud import backproject, camera_matrix, write_ply
from depthnet.runtime.frames import VIDEO_EXTENSIONS, as_bgr, media_files
from depthnet.viz import COLORMAPS, colorize_depth, open_video_writer

__all__ = ["FORMATS", "VIDEO_EXTENSIONS", "build_parser", "colorbar_image", "main", "nice_step"]

FORMATS = ("png16", "npy", "color", "ply")
SUFFIXES = {"png16": ".depth.png", "npy": ".depth.npy", "color": ".color.png", "ply": ".ply"}

EXIT_OK, EXIT_NOTHING, EXIT_USAGE = 0, 1, 2
PROG = "depthnet predict"


# ----------------------------------------------------------------------------- colour bar
def nice_step(vmax: float, max_ticks: int) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k giving at most ``max_ticks`` intervals over 0..vmax."""
    raw = vmax / max(1, max_ticks)
    base = 10.0 ** np.floor(np.log10(raw))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * base >= raw:
            return float(m * base)
    return float(10.0 * base)  # pragma: no cover - the loop always returns


def colorbar_image(depth: np.ndarray, max_depth: float, cmap: str = "magma") -> np.ndarray:
    """[coloured depth | colour bar | tick labels in metres] as one BGR uint8 image.

    The depth is coloured over the fixed range 0..max_depth (`depthnet.viz.colorize_depth`,
    invalid pixels black); the bar runs from max_depth at the top to 0 at the bottom, with
    ticks at a round step, the text scaled with the image height.
    """
    colored = colorize_depth(depth, max_depth, cmap)
    h = colored.shape[0]
    scale = float(np.clip(h / 600.0, 0.3, 1.5))
    thick = 1 if scale < 0.8 else 2
    font = cv2.FONT_HERSHEY_SIMPLEX
    (_, th), base = cv2.getTextSize("0 m", font, scale, thick)
    step = nice_step(max_depth, max(1, min(10, h // (3 * (th + base)))))
    ticks = list(np.arange(0.0, max_depth + 1e-9, step))
    if max_depth - ticks[-1] > 0.3 * step:
        ticks.append(max_depth)
    decimals = next(d for d in range(4) if all(abs(round(t, d) - t) < 1e-9 for t in ticks) or d == 3)
    labels = [f"{t:.{decimals}f} m" for t in ticks]
    text_w = max(cv2.getTextSize(lab, font, scale, thick)[0][0] for lab in labels)
    gap, bar_w = max(3, h // 100), max(8, h // 25)
    ramp = np.linspace(max_depth, 0.0, h, dtype=np.float32)[:, None].repeat(bar_w, axis=1)
    panel = np.zeros((h, gap + bar_w + gap + text_w + 2 * gap, 3), np.uint8)
    panel[:, gap : gap + bar_w] = colorize_depth(ramp, max_depth, cmap)
    for value, label in zip(ticks, labels):
        y = int(round((1.0 - value / max_depth) * (h - 1)))
        cv2.line(panel, (gap + bar_w - max(2, bar_w // 3), y), (gap + bar_w + 1, y), (255, 255, 255), 1)
        ty = int(np.clip(y + th // 2, th + 1, h - base - 1))
        cv2.putText(panel, label, (gap + bar_w + gap, ty), font, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return np.hstack([colored, panel])


# ----------------------------------------------------------------------------- inputs
@dataclass
class Item:
    """One input file and the output path stem it maps to (under ``--out``, without suffix)."""

    path: Path
    stem: Path
    video: bool


@dataclass
class Report:
    processed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    frames: int = 0
    runtime: str = ""  # the backend and precision that ran, and why (``auto``)


def expand_inputs(specs: Sequence[str]) -> tuple[list[Item], list[str]]:
    """The files of each ``--input`` (a file, a folder searched recursively, or a glob) with the
    output stem that mirrors its place under the folder / glob root; plus the specs that match
    nothing. Output stems that would collide keep the input's extension (``a.jpg``, ``a.png``)."""
    found: list[tuple[Path, Path]] = []
    missing: list[str] = []
    for spec in specs:
        files, reason = media_files(spec)
        found += files
        if reason:
            missing.append(reason)
    seen: set[Path] = set()
    unique = []
    for p, rel in found:  # the same file through two specs is done once
        if p.resolve() not in seen:
            seen.add(p.resolve())
            unique.append((p, rel))
    stems = [rel.with_suffix("") for _, rel in unique]
    counts: dict[Path, int] = {}
    for s in stems:
        counts[s] = counts.get(s, 0) + 1
    items, used = [], set()
    for (p, rel), stem in zip(unique, stems):
        if counts[stem] > 1:
            stem = rel
        base, n = stem, 2
        while stem in used:
            stem = base.with_name(f"{base.name}_{n}")
            n += 1
        used.add(stem)
        items.append(Item(p, stem, p.suffix.lower() in VIDEO_EXTENSIONS))
    return items, missing


# ----------------------------------------------------------------------------- outputs
@dataclass
class Writer:
    """Writes the requested formats of one depth map."""

    formats: tuple[str, ...]
    max_depth: float
    cut_depth: float | None
    cmap: str
    intrinsics_px: tuple[float, float, float, float] | None
    hfov_deg: float | None

    def write(self, stem: Path, image: np.ndarray, depth: np.ndarray) -> None:
        stem.parent.mkdir(parents=True, exist_ok=True)
        shown = depth if self.cut_depth is None else np.where(depth <= self.cut_depth, depth, 0.0)
        if "png16" in self.formats:
            _imwrite(_out(stem, "png16"), depth_to_mm_uint16(shown))
        if "npy" in self.formats:
            np.save(_out(stem, "npy"), depth.astype(np.float32))
        if "color" in self.formats:
            _imwrite(_out(stem, "color"), colorbar_image(depth, self.max_depth, self.cmap))
        if "ply" in self.formats:
            K = camera_matrix(*depth.shape, intrinsics_px=self.intrinsics_px, hfov_deg=self.hfov_deg)
            points, valid = backproject(depth, K, max_depth=self.cut_depth)
            write_ply(_out(stem, "ply"), points, image[valid][:, ::-1])


def _out(stem: Path, fmt: str) -> Path:
    return stem.with_name(stem.name + SUFFIXES[fmt])


def _imwrite(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")


def _video(est, item: Item, out: Path, writer: Writer, per_frame: bool, report: Report, quiet: bool) -> bool:
    """Depth video (and per-frame files) of one video file; False when no frame could be read."""
    cap = cv2.VideoCapture(str(item.path))
    if not cap.isOpened():
        report.skipped.append(f"{item.path}: cannot open as a video")
        return False
    fps = cap.get(cv2.CAP_PROP_FPS)
    fps = fps if fps and 0 < fps < 1000 else 30.0
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    stem = out / item.stem
    sink, done, bad, index = None, 0, 0, 0
    progress = tqdm(total=total, desc=item.path.name, unit="frame", leave=False, disable=quiet)
    try:
        while total is None or index < total:
            ok, raw = cap.read()
            frame, _ = as_bgr(raw) if ok else (None, None)
            if frame is None:
                # the end, unless the decoder is short of the frame count (a corrupt frame)
                if total is None or cap.get(cv2.CAP_PROP_POS_FRAMES) >= total or bad >= 30:
                    break
                bad += 1
                index += 1
                continue
            depth = est.predict(frame)
            canvas = colorbar_image(depth, writer.max_depth, writer.cmap)
            if sink is None:
                target = _video_path(stem)
                target.parent.mkdir(parents=True, exist_ok=True)
                sink, _ = open_video_writer(
                    target, fps, (canvas.shape[1], canvas.shape[0])
                )  # H.264 or named mp4v
            sink.write(canvas)
            if per_frame:
                writer.write(stem / f"{item.stem.name}_{index:06d}", frame, depth)
            done += 1
            index += 1
            progress.update()
    finally:
        progress.close()
        cap.release()
        if sink is not None:
            sink.release()
    if bad:
        report.skipped.append(f"{item.path}: {bad} unreadable frame(s)")
    if not done:
        report.skipped.append(f"{item.path}: no readable frame")
        return False
    report.frames += done
    return True


def _video_path(stem: Path) -> Path:
    return stem.with_name(stem.name + ".depth.mp4")


# ----------------------------------------------------------------------------- the CLI
def _intrinsics(text: str) -> tuple[float, float, float, float]:
    """``fx,fy,cx,cy``: four finite numbers, the focal lengths > 0 (pixels)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(
            f"expected fx,fy,cx,cy: 4 comma-separated finite numbers, got {text!r}"
        )
    if not (values[0] > 0 and values[1] > 0):
        raise argparse.ArgumentTypeError(f"the focal lengths fx, fy must be > 0 pixels, got {text!r}")
    return values  # type: ignore[return-value]


def _hfov(text: str) -> float:
    """A horizontal field of view in degrees, 0 < hfov < 180."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of degrees, got {text!r}") from None
    if not 0 < value < 180:  # NaN fails too
        raise argparse.ArgumentTypeError(f"must be in (0, 180) degrees, got {text}")
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _max_side(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 32:
        raise argparse.ArgumentTypeError(f"must be >= 32 pixels, got {value}")
    return value


def _formats(text: str) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
    unknown = [n for n in names if n not in FORMATS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown {unknown or text!r}; choose from {','.join(FORMATS)}")
    return names


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Metric depth for images, folders, globs and videos: 16-bit PNG, .npy, colour map, point cloud.",
    )
    p.add_argument("--model", required=True, help="exported .onnx, depthnet checkpoint or saved model folder")
    p.add_argument(
        "--input", required=True, nargs="+", help="image, video, folder (recursive) or glob ('*.jpg')"
    )
    p.add_argument("--out", required=True, type=Path, help="output folder (mirrors the input folders)")
    p.add_argument(
        "--format", type=_formats, default=("png16", "color"), help=f"comma-separated of {','.join(FORMATS)}"
    )
    cam = p.add_mutually_exclusive_group()
    cam.add_argument(
        "--intrinsics",
        type=_intrinsics,
        help="fx,fy,cx,cy in pixels of the input",
    )
    cam.add_argument(
        "--hfov", type=_hfov, help="horizontal field of view in degrees (centred principal point)"
    )
    p.add_argument(
        "--max-depth", type=_positive, help="colour range 0..M m; deeper pixels invalid in png16/ply"
    )
    p.add_argument("--cmap", default="magma", choices=sorted(COLORMAPS))
    p.add_argument("--video-frames", action="store_true", help="also write the per-frame files of videos")
    p.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N | tensorrt (ONNX)")
    p.add_argument(
        "--backend",
        choices=("auto", "onnxruntime", "openvino", "torch"),
        default="auto",
        help="runtime; auto (default): OpenVINO for an exported model where installed, else onnxruntime; "
        "torch for a checkpoint (depthnet info shows the choice)",
    )
    p.add_argument(
        "--precision",
        default="auto",
        help="auto (default: bf16 where the CPU runs it natively, a measured int8 variant, else fp32) | "
        "fp32 | bf16 (PyTorch, OpenVINO); an exported variant for ONNX Runtime",
    )
    p.add_argument("--flip-tta", action="store_true", help="average with the mirrored image's prediction")
    p.add_argument("--max-side", type=_max_side, help="shrink inputs whose longer side exceeds this first")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _check_writable(out: Path) -> str | None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".depthnet-write-test-"):
            pass
    except OSError as e:
        return f"--out {out}: not writable ({e.strerror or e})"
    return None


#: options whose value may start with a minus sign (a negative focal is refused by its check,
#: not taken for an unknown option: argparse reads "-500,500,48,32" as a flag)
NUMBER_FLAGS = ("--intrinsics", "--hfov")


def _numbers_after(argv: Sequence[str] | None, flags: Sequence[str]) -> list[str]:
    """``argv`` with ``FLAG -NUMBER...`` written as ``FLAG=-NUMBER...`` for the given flags."""
    args = list(sys.argv[1:] if argv is None else argv)
    out: list[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        nxt = args[i + 1] if i + 1 < len(args) else ""
        if a in flags and len(nxt) > 1 and nxt[0] == "-" and (nxt[1].isdigit() or nxt[1] == "."):
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_numbers_after(argv, NUMBER_FLAGS))  # every option checked here (exit 2)
    items, missing = expand_inputs(args.input)
    if not items:  # before the output folder is made
        print(error_line(PROG, "--input: no input files: " + "; ".join(missing)), file=sys.stderr)
        return EXIT_USAGE
    problem = _check_writable(args.out)
    if problem is not None:  # before the model is loaded and any work is done
        print(error_line(PROG, problem), file=sys.stderr)
        return EXIT_USAGE
    report = Report(skipped=list(missing))
    try:
        est = load(
            args.model,
            args.device,
            args.precision,
            flip_tta=args.flip_tta,
            max_side=args.max_side,
            backend=args.backend,
        )
    except (OSError, ValueError, ModelInputError, ProviderUnavailableError) as e:
        print(error_line(PROG, f"cannot load --model {args.model}: {e}"), file=sys.stderr)
        return EXIT_USAGE
    report.runtime = est.choice.line() if est.choice is not None else ", ".join(est.providers)
    print(f"depthnet predict: {report.runtime}; {', '.join(est.providers)}", file=sys.stderr)
    writer = Writer(
        formats=args.format,
        max_depth=float(args.max_depth or est.max_depth),
        cut_depth=args.max_depth,
        cmap=args.cmap,
        intrinsics_px=args.intrinsics,
        hfov_deg=args.hfov,
    )
    bar = tqdm(items, desc="depthnet predict", unit="input", disable=args.quiet)
    for item in bar:
        try:
            if item.video:
                ok = _video(est, item, args.out, writer, args.video_frames, report, args.quiet)
            else:
                image = read_image(item.path)
                writer.write(args.out / item.stem, image, est.predict(image))
                report.frames += 1
                ok = True
        except ImageError as e:
            report.skipped.append(str(e))
            ok = False
        except OSError as e:
            report.skipped.append(f"{item.path}: {e}")
            ok = False
        if ok:
            report.processed.append(str(item.path))
    bar.close()
    _summary(report, args.out)
    return EXIT_OK if report.processed else EXIT_NOTHING


def _summary(report: Report, out: Path) -> None:
    print(
        f"depthnet predict: {len(report.processed)} input(s), {report.frames} depth map(s) written to {out}"
        + (f" ({report.runtime})" if report.runtime else ""),
        file=sys.stderr,
    )
    if report.skipped:
        print(f"skipped ({len(report.skipped)}):", file=sys.stderr)
        for line in report.skipped:
            print(f"  {line}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
