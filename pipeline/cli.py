"""``marangoni`` command line: a thin ``main() -> int`` over the library.

    marangoni bake SCENE|default [--frames 1001-1100] [--cache DIR] [--resim] [--threads N]
                   [--jobs N] [--force STAGE] [-v|-q]
    marangoni info [CACHE] [--verify]
    marangoni preview [CACHE] [--frames A-B] [--out DIR] [--size WxH] [--color temperature|concentration|speed|melt]
    marangoni clean [CACHE] [--dry-run]
    marangoni farm SCENE [SCENE ...] --cache DIR [--wedge KEY=V1,V2,...] [--scheduler ADDR | --workers N]

Exit codes: 0 ok, 2 bad input (scene, assets, arguments), 3 simulation failure (a step failed after
its retries; the frames before it are surfaced and exported), 4 corrupted cache file, 5 cache busy
(another bake holds it), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM from a farm scheduler),
1 internal error (a bug: one message names the stage, the frame and the crash log with the full
traceback, ``CACHE/logs/crash-*.log``; ``-v`` also prints it). Completed frames are always kept: the
next bake resumes.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import time

from .errors import InternalError, PipelineError, Terminated, caused_by_terminated

log = logging.getLogger("marangoni")
from .farm import _ranges as _frame_ranges  # noqa: E402
from .farm import add_farm_parser, run_farm  # noqa: E402  (own line: merges with edits of the imports)

EXIT_OK, EXIT_INPUT, EXIT_SIM, EXIT_CACHE, EXIT_BUSY, EXIT_INTERRUPT, EXIT_TERM = 0, 2, 3, 4, 5, 130, 143


def _on_sigterm(signum, frame):
    raise Terminated()


def add_frames_args(p: argparse.ArgumentParser, help_text: str) -> None:
    """Reusable ``--frames`` group (studio ranges ``1001-1100`` or a single frame)."""
    p.add_argument("--frames", "-f", metavar="START-END", help=help_text)


def add_cache_arg(p: argparse.ArgumentParser, positional: bool = False) -> None:
    if positional:
        p.add_argument("cache", nargs="?", default="cache", help="cache folder (default: ./cache)")
    else:
        p.add_argument("--cache", "-c", default="cache", metavar="DIR", help="cache folder (default: ./cache)")


def add_logging_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="count", default=0, help="more output (debug)")
    g.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")


def build_parser() -> argparse.ArgumentParser:
    from .stages import STAGES

    ap = argparse.ArgumentParser(prog="marangoni", description="Marangoni MPM liquids: bake scenes to "
                                 "OpenVDB level sets and USD particle caches.")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    b = sub.add_parser("bake", help="bake a scene (TOML file, USD stage, or 'default')")
    b.add_argument("scene", help="scene .toml, a USD stage (.usd/.usda/.usdc), or 'default' (built-in dam break)")
    add_frames_args(b, "frames to produce (default: the scene's range); simulation always starts at the "
                       "scene's first frame or the last checkpoint")
    add_cache_arg(b)
    b.add_argument("--resim", action="store_true",
                   help="re-simulate --frames from the checkpoint before them and rewrite their outputs")
    b.add_argument("--threads", "-t", type=int, default=None, metavar="N", help="solver threads")
    b.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                   help="worker processes for per-frame surfacing and export (default 1)")
    b.add_argument("--force", action="append", default=[], choices=STAGES, metavar="STAGE",
                   help=f"recompute STAGE and everything after it ({', '.join(STAGES)}); repeatable")
    b.add_argument("--strict", action="store_true", help="refuse meshes that are not closed instead of repairing them")
    add_logging_args(b)
    i = sub.add_parser("info", help="stages, keys, frames present and what is stale in a cache")
    add_cache_arg(i, positional=True)
    i.add_argument("--verify", action="store_true",
                   help="also check every file against its manifest checksum (exit 4 when one fails)")
    add_logging_args(i)
    pr = sub.add_parser("preview", help="render the surface of each frame to PNG plus a contact sheet")
    add_cache_arg(pr, positional=True)
    add_frames_args(pr, "frames to render (default: all baked)")
    pr.add_argument("--out", "-o", default=None, metavar="DIR", help="output folder (default: CACHE/preview)")
    pr.add_argument("--size", default="640x480", metavar="WxH", help="image size in pixels")
    pr.add_argument("--color", default=None, choices=("temperature", "concentration", "speed", "melt"),
                    help="paint the surface by this field of the surface VDB (a colour scale over the frames)")
    add_logging_args(pr)
    c = sub.add_parser("clean", help="delete stage outputs the latest bake does not use ('old' in info)")
    add_cache_arg(c, positional=True)
    c.add_argument("--dry-run", "-n", action="store_true", help="only list what would be deleted")
    add_logging_args(c)
    add_farm_parser(sub)
    return ap


def setup_logging(args) -> None:
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)-7s %(message)s", datefmt="%H:%M:%S",
                        stream=sys.stderr, force=True)
    # -v is the tool's debug output, not the compiler's: Numba logs every bytecode it compiles at DEBUG
    logging.getLogger("numba").setLevel(logging.WARNING)


def cmd_bake(args) -> int:
    from .scene import load_scene, parse_frames
    from .stages import BakeOptions, bake

    if args.threads is not None:
        import numba

        from .errors import SceneError

        if not 1 <= args.threads <= numba.config.NUMBA_NUM_THREADS:
            raise SceneError(f"--threads must be between 1 and {numba.config.NUMBA_NUM_THREADS} (the Numba "
                             f"thread pool; set NUMBA_NUM_THREADS to raise it), got {args.threads}")
    scene = load_scene(args.scene, strict=args.strict)
    frames = parse_frames(args.frames, "--frames") if args.frames else None
    progress = sys.stderr.isatty() and not args.quiet
    if args.jobs < 1:
        from .errors import SceneError

        raise SceneError(f"--jobs must be >= 1, got {args.jobs}")
    opts = BakeOptions(cache=args.cache, frames=frames, resim=args.resim, threads=args.threads,
                       force=tuple(args.force), progress=progress, jobs=args.jobs)
    t = time.perf_counter()
    ctx = contextlib.nullcontext()
    if progress:
        from tqdm.contrib.logging import logging_redirect_tqdm

        ctx = logging_redirect_tqdm()
    with ctx:
        summary = bake(scene, opts)
    root = os.path.abspath(args.cache)
    ran = [st for st, s in summary.items() if s["ran"]]
    log.info("bake '%s' done in %.1f s; ran: %s", scene.name, time.perf_counter() - t, ", ".join(ran) or "nothing")
    log.info("USD: %s", os.path.join(root, f"{scene.name}.usda"))
    log.info("VDB: %s", os.path.join(root, "surface", summary["surface"]["key"], "surface.####.vdb"))
    return EXIT_OK


def cmd_info(args) -> int:
    from .preview import read_bake
    from .stages import STAGES

    root = os.path.abspath(args.cache)
    doc = read_bake(root)
    current = None
    note = ""
    builtin = {"<default>": "default", "<drop>": "drop"}
    if os.path.exists(doc.get("scene", "")) or doc.get("scene") in builtin:
        from .scene import load_scene
        from .stages import stage_keys

        try:
            scene = load_scene(builtin.get(doc["scene"], doc["scene"]))
            current = {st: k for st, (k, _) in stage_keys(scene).items()}
        except PipelineError as exc:
            note = f" (cannot re-read it: {exc})"
    else:
        note = " (file no longer exists: staleness unknown)"
    from .cache import sha256_file

    bad = []
    print(f"cache  {root}")
    print(f"scene  {doc.get('scene')}{note}")
    print(f"usd    {os.path.join(root, doc.get('name', '?') + '.usda')}")
    for st in STAGES:
        key = doc["keys"][st]
        path = os.path.join(root, st, key[:12])
        man = os.path.join(path, "manifest.json")
        m = {}
        if os.path.exists(man):
            with open(man) as f:
                m = json.load(f)
        frames = sorted(int(f) for f in m.get("frames", {}))
        what = _ranges(frames) if frames else ("complete" if m.get("complete") else "missing")
        stale = "" if current is None else ("  STALE (scene changed: next bake recomputes)"
                                            if current[st] != key else "  current")
        print(f"{st:9s} {key[:12]}  {what}{stale}")
        if args.verify and m:
            listed = dict(m.get("files", {}))
            for e in m.get("frames", {}).values():
                listed.update(e["files"])
            for name, digest in sorted(listed.items()):
                p = os.path.join(path, name)
                if not os.path.exists(p):
                    bad.append(f"{p}: missing")
                elif sha256_file(p) != digest:
                    bad.append(f"{p}: checksum mismatch (corrupted or truncated)")
        others = sorted(d for d in os.listdir(os.path.join(root, st)) if d != key[:12]) if os.path.isdir(
            os.path.join(root, st)) else []
        for d in others:
            print(f"{'':9s} {d}  old (not used by the latest bake)")
    if args.verify:
        for b in bad:
            print(f"BAD    {b}")
        print("verify: all files match their checksums" if not bad else f"verify: {len(bad)} bad file(s); "
              "re-run the bake to recompute them (checkpoints: --frames F-END --resim)")
        if bad:
            return EXIT_CACHE
    return EXIT_OK


def _ranges(frames: list) -> str:
    return "frames " + _frame_ranges(frames)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff")
"""``preview --out`` names a folder: a name with one of these suffixes is refused."""


def cmd_preview(args) -> int:
    from .errors import SceneError
    from .preview import render
    from .scene import parse_frames

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise SceneError(f"--size: expected WIDTHxHEIGHT like 640x480, got {args.size!r}") from None
    frames = parse_frames(args.frames, "--frames") if args.frames else None
    out = args.out or os.path.join(args.cache, "preview")
    if os.path.isfile(out) or os.path.splitext(out)[1].lower() in IMAGE_SUFFIXES:
        # a file name would become a folder named like an image (or collide with a file)
        raise SceneError(f"--out {args.out}: a folder is expected (the frames' surface.<frame>.png and "
                         f"contact_sheet.png are written into it); give a folder, e.g. --out "
                         f"{os.path.splitext(out)[0] or 'preview'}")
    pngs = render(os.path.abspath(args.cache), out, frames, (w, h), color=args.color)
    for p in pngs:
        log.info("wrote %s", p)
    return EXIT_OK


def cmd_clean(args) -> int:
    import shutil

    from .cache import CacheLock
    from .preview import read_bake
    from .stages import STAGES

    root = os.path.abspath(args.cache)
    doc = read_bake(root)
    with CacheLock(root):
        for st in STAGES:
            folder = os.path.join(root, st)
            if not os.path.isdir(folder):
                continue
            for d in sorted(os.listdir(folder)):
                if d != doc["keys"][st][:12]:
                    path = os.path.join(folder, d)
                    log.info("%s %s", "would delete" if args.dry_run else "deleting", path)
                    if not args.dry_run:
                        shutil.rmtree(path)
    return EXIT_OK


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args)
    cmd = {"bake": cmd_bake, "info": cmd_info, "preview": cmd_preview, "clean": cmd_clean,
           "farm": run_farm}[args.command]
    import signal

    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return cmd(args)
    except Terminated:
        log.error("terminated (SIGTERM); completed frames are kept, the next bake resumes after them")
        return EXIT_TERM
    except PipelineError as exc:
        if isinstance(exc, InternalError) and args.verbose and exc.__cause__ is not None:
            log.error("traceback:", exc_info=exc.__cause__)
        log.error("%s", exc)
        return exc.exit_code
    except KeyboardInterrupt:
        log.error("interrupted; completed frames are kept, the next bake resumes after them")
        return EXIT_INTERRUPT
    except Exception as exc:
        if caused_by_terminated(exc):
            log.error("terminated (SIGTERM); completed frames are kept, the next bake resumes after them")
            return EXIT_TERM
        # a bug outside the bake stages (argument handling, info, preview): one line and a crash log
        from .crashlog import write_crash_log

        folder = getattr(args, "cache", None) if args.command == "bake" else None
        err = InternalError(f"'marangoni {args.command}'")
        err.__cause__ = exc
        err.log_path = write_crash_log(folder, exc, f"marangoni {args.command}")
        if args.verbose:
            log.error("traceback:", exc_info=exc)
        log.error("%s", err)
        return err.exit_code
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
