"""Episode viewer: static HTML pages over a run directory, built from its files alone.

``write_report(run_dir)`` writes ``viewer.html`` at the run root (summary, plots, episode table) and
one ``episodes/<key>/viewer.html`` per episode: a timeline of model calls, each with the images its
request carried (TRAIN, retained LIVE anchors, gaps, the current observation), the ``act`` matrix as
small plots, the execution note, the receipt, the privileged score reached so far, and the call's
tokens. Pages reference images, plots and the MP4 by relative path, so they open from disk; inline
CSS and a few lines of script, nothing fetched from the network. ``serve`` puts the same pages on
127.0.0.1 and rebuilds a page when its episode has new files (watching a run in progress).

Reads files only: no simulator, provider or plotting imports.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import cast

from .pages import FINISHED_MARK, _split_current, episode_html, index_html, write_episode_page, write_report
from .plots import act_plot, score_strip
from .read import (
    ARM_COLUMNS,
    KIND_LABELS,
    PAGE,
    CallView,
    EpisodeView,
    Item,
    RequestContext,
    arm_names,
    check_run_dir,
    episode_keys,
    load_episode,
    parse_request,
    step_bounds,
)
from .rerun import camera_tiles, commanded_poses, export_rerun, state_prefixes
from .server import serve, serve_in_thread

# --------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m roboicl_core view",
        description="Write a static HTML viewer (viewer.html) into a run directory, optionally serve it.")
    p.add_argument("run_dir", help="a run directory (runs/... or multirun/.../N)")
    p.add_argument("--serve", action="store_true", help="serve the run directory on 127.0.0.1")
    p.add_argument("--port", type=int, default=8765, help="port for --serve (default 8765; 0 picks one)")
    p.add_argument("--force", action="store_true", help="rebuild every episode page, even unchanged ones")
    p.add_argument("--rerun", metavar="EPISODE", help="also export EPISODE (a key under episodes/) as a "
                   "Rerun .rrd recording (needs the 'rerun' extra)")
    return p


def main(run_dir: str | None, args: Sequence[str] = ()) -> int:
    """``python -m roboicl_core view RUN_DIR [--serve] [--port N] [--force] [--rerun EPISODE]``."""
    argv = [a for a in [run_dir or "", *args] if a != ""]
    opts = _parser().parse_args(argv)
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
    "ARM_COLUMNS", "FINISHED_MARK", "KIND_LABELS", "PAGE", "CallView", "EpisodeView", "Item", "RequestContext",
    "_split_current", "act_plot", "arm_names", "camera_tiles", "check_run_dir", "commanded_poses", "episode_html",
    "episode_keys", "export_rerun", "index_html", "load_episode", "main", "parse_request", "score_strip", "serve",
    "serve_in_thread", "state_prefixes", "step_bounds", "write_episode_page", "write_report",
]
