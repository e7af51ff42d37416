"""Episode viewer: static HTML pages over a run directory, built from its files alone.

``write_report(run_dir)`` writes ``viewer.html`` at the run root (summary, plots, episode table) and
one ``episodes/<key>/viewer.html`` per episode: a timeline of model calls, each with the images its
request carried (TRAIN, retained LIVE anchors, gaps, the current observation), the ``act`` matrix as
small plots, the execution note, the receipt, the privileged score reached so far, and the call's
tokens. Pages reference images, plots and the MP4 by relative path, so they open from disk; inline
CSS and a few lines of script, nothing fetched from the network. ``serve`` puts the same pages on
127.0.0.1 and rebuilds a page when its episode has new files (watching a run in progress).
``write_compare(RUN_A, RUN_B)`` writes a page of two runs side by side (``compare.html``); the sweep
page (``sweep.comparison_html``) is rendered here too.

Reads files only: no simulator, provider or plotting imports.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import cast

from .compare import compare_html, write_compare
from .pages import FINISHED_MARK, _split_current, episode_html, index_html, write_episode_page, write_report
from .plots import act_plot, score_strip
from .read import (
    KIND_LABELS,
    PAGE,
    CallView,
    EpisodeView,
    Item,
    RequestContext,
    arm_names,
    call_flags,
    check_run_dir,
    commanded_poses,
    decision_states,
    episode_keys,
    load_episode,
    measured,
    parse_request,
    state_prefixes,
    step_bounds,
    video_frame_steps,
)
from .rerun import camera_tiles, export_rerun
from .server import serve, serve_in_thread

# --------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m roboicl_core view",
        description="Write a static HTML viewer (viewer.html) into a run directory, optionally serve it; "
                    "with two run directories, also a page comparing them side by side.")
    p.add_argument("run_dir", help="a run directory (runs/... or multirun/.../N)")
    p.add_argument("run_b", nargs="?", metavar="RUN_B", help="a second run directory: also write the compare page "
                   "(RUN_DIR/compare.html, or --out): settings, summaries and each episode both ran, side by side")
    p.add_argument("--out", metavar="FILE", help="where the compare page goes (default RUN_DIR/compare.html)")
    p.add_argument("--serve", action="store_true", help="serve the run directory on 127.0.0.1")
    p.add_argument("--port", type=int, default=8765, help="port for --serve (default 8765; 0 picks one)")
    p.add_argument("--force", action="store_true", help="rebuild every episode page, even unchanged ones")
    p.add_argument("--rerun", metavar="EPISODE", help="also export EPISODE (a key under episodes/) as a "
                   "Rerun .rrd recording (needs the 'rerun' extra)")
    return p


def main(run_dir: str | None, args: Sequence[str] = ()) -> int:
    """``python -m roboicl_core view RUN_DIR [--serve] [--port N] [--force] [--rerun EPISODE]`` or
    ``view RUN_A RUN_B [--out FILE]``."""
    argv = [a for a in [run_dir or "", *args] if a != ""]
    opts = _parser().parse_args(argv)
    if opts.run_b is None and opts.out is not None:
        print("roboicl: error: --out names the compare page; give a second run directory (view RUN_A RUN_B "
              "--out FILE).", file=sys.stderr)
        return 2
    if opts.run_b is not None and (opts.serve or opts.rerun):
        print("roboicl: error: --serve and --rerun take one run directory; run view RUN_DIR --serve for each "
              "run, or drop RUN_B.", file=sys.stderr)
        return 2
    if opts.run_b is not None:
        try:
            page = write_compare(opts.run_dir, opts.run_b, opts.out)
        except (OSError, ValueError) as exc:
            print(f"roboicl: error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {page}")
        return 0
    try:
        index = write_report(opts.run_dir, force=opts.force)
    except ValueError as exc:
        print(f"roboicl: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {index}")
    if opts.rerun:
        try:
            out = export_rerun(opts.run_dir, opts.rerun)
        except (ImportError, ValueError) as exc:
            print(f"roboicl: error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {out}")
    if opts.serve:
        try:
            server = serve(opts.run_dir, opts.port)
        except OSError as exc:
            print(f"roboicl: error: cannot listen on 127.0.0.1:{opts.port} ({exc.strerror}); "
                  "pick another with --port N (0 picks a free one).", file=sys.stderr)
            return 2
        host, port = cast("tuple[str, int]", server.server_address[:2])  # AF_INET: typeshed also allows bytes
        print(f"serving http://{host}:{port}/{PAGE} (Ctrl-C to stop)")
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            server.server_close()
    return 0


__all__ = [
    "FINISHED_MARK", "KIND_LABELS", "PAGE", "CallView", "EpisodeView", "Item", "RequestContext",
    "_split_current", "act_plot", "arm_names", "call_flags", "camera_tiles", "check_run_dir", "commanded_poses",
    "compare_html", "decision_states", "episode_html", "episode_keys", "export_rerun", "index_html", "load_episode",
    "main", "measured", "parse_request", "score_strip", "serve", "serve_in_thread", "state_prefixes", "step_bounds",
    "video_frame_steps", "write_compare", "write_episode_page", "write_report",
]
