"""A live view of the loop in Foxglove: ``./ehs view`` serves the running graph's topics on a
Foxglove WebSocket server (foxglove-sdk; the C++ foxglove_bridge is not in the PyPI wheels).

Open Foxglove, connect to ``ws://127.0.0.1:8765`` (Open connection > Foxglove WebSocket), and
import the layout ``docs/foxglove/ehs_live.json`` (``--write-layout FILE`` writes it anew).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    from ehs_app.live_view import DEFAULT_PORT
    v = sub.add_parser('view', help='serve the live graph to Foxglove (WebSocket, like '
                       'foxglove_bridge) until Ctrl-C', description=__doc__)
    v.add_argument('--namespace', default='', help='the graph under this namespace')
    v.add_argument('--port', type=int, default=DEFAULT_PORT, help='TCP port (0: a free one)')
    v.add_argument('--host', default='127.0.0.1',
                   help='address to listen on (default loopback; 0.0.0.0 serves other hosts)')
    v.add_argument('--every', type=int, default=1, metavar='N',
                   help='forward every N-th message of the per-sample topics (10: 100 Hz of a '
                   '1 kHz loop)')
    v.add_argument('--all-topics', action='store_true', help='also the state and the ground '
                   'truth (by default only the per-sample topics the layout plots: each more '
                   'costs this process ~1.5 %% of a core at 1 kHz)')
    v.add_argument('--session', type=Path, help='also follow this tuning session\'s '
                   'evaluations as they are logged (a twin session has no ROS topics)')
    v.add_argument('--write-layout', type=Path, metavar='FILE',
                   help='write the Foxglove layout to FILE and exit')
    v.set_defaults(func=cmd_view)


def cmd_view(a: argparse.Namespace) -> int:
    """Serve until Ctrl-C, one line of forwarded-message counts every 5 s."""
    from ehs_app.live_view import LiveView, layout_json
    if a.write_layout is not None:
        a.write_layout.write_text(layout_json())
        print(f'layout written to {a.write_layout}')
        return 0
    if a.every < 1:
        print(f'error: --every must be at least 1 (got {a.every})', file=sys.stderr)
        return 2
    from ehs_episodes.graph import init_ros
    init_ros()
    view = LiveView(a.namespace, host=a.host, port=a.port, every=a.every,
                    all_topics=a.all_topics, session=a.session)
    print(f'Foxglove live view on ws://{a.host}:{view.port} (graph namespace '
          f'{a.namespace or "/"}; layout docs/foxglove/ehs_live.json); Ctrl-C stops', flush=True)
    try:
        while True:
            time.sleep(5.0)
            shown = ', '.join(f'{k} {n}' for k, n in sorted(view.counts.items())) or 'nothing yet'
            print(f'forwarded: {shown}', flush=True)
    finally:  # (Ctrl-C: the CLI's Interrupted, exit 130)
        view.close()
