"""The Bokeh server: a page for each browser tab, on this machine's loopback by default.

Bokeh's server is a Tornado application; its JavaScript ships inside the bokeh wheel and is
served from here (/static), so the page fetches nothing from anywhere else. Each tab is a
Bokeh session with its own `Page`; every page reads the same feeds (the live `Directory`'s
or one `Replay`). Sessions whose tab is gone are dropped after UNUSED_SESSION_S.
"""

from __future__ import annotations

import errno
import logging
import sys
from collections.abc import Callable, Mapping
from functools import partial

from bokeh.application import Application
from bokeh.application.handlers.function import FunctionHandler
from bokeh.document import Document
from bokeh.server.server import Server

from rig.dashboard import DashboardError
from rig.dashboard.feed import Feed
from rig.dashboard.page import Page

UNUSED_SESSION_S = 10  # a session no tab has connected to for this long is dropped
# A tab closed while its session still ticks: Bokeh warns of every update it could not send.
logging.getLogger("bokeh.server.views.ws").setLevel(logging.ERROR)
Feeds = Callable[[], Mapping[str, Feed]]


class Dashboard:
    """The server: listening from the start, so that a port in use is said before anything
    else is tried; serving pages once `run` is given the feeds they read."""

    def __init__(self, host: str, port: int, where: str, replay: bool) -> None:
        self.where = where
        self.url = f"http://{f'[{host}]' if ':' in host else host}:{port}/"
        self._feeds: Feeds = dict
        app = Application(FunctionHandler(partial(_page, dashboard=self, replay=replay)))
        origins = [f"{host}:{port}"] + ([f"localhost:{port}"] if host in ("127.0.0.1", "::1", "localhost") else [])
        try:
            self.server = Server(
                {"/": app},
                address=host,
                port=port,
                allow_websocket_origin=origins,
                num_procs=1,
                unused_session_lifetime_milliseconds=UNUSED_SESSION_S * 1000,
                check_unused_sessions_milliseconds=UNUSED_SESSION_S * 500,
            )
        except OSError as e:
            in_use = e.errno == errno.EADDRINUSE
            why = f"port {port} is in use (another dashboard? --port picks another)" if in_use else e.strerror
            raise DashboardError(f"cannot serve on {host}:{port}: {why}") from None

    def run(self, feeds: Feeds) -> None:
        """Serve pages reading `feeds` until interrupted (Ctrl-C returns)."""
        self._feeds = feeds
        self.server.start()
        print(f"dashboard: {self.url} ({self.where}; Ctrl-C ends it)", flush=True)
        try:
            self.server.io_loop.start()
        except KeyboardInterrupt:
            print("dashboard: stopped", file=sys.stderr)
        finally:
            self.server.stop()

    def stop(self) -> None:
        """End `run` (from any thread)."""
        self.server.io_loop.add_callback(self.server.io_loop.stop)

    def feeds(self) -> Mapping[str, Feed]:
        return self._feeds()


def _page(doc: Document, dashboard: Dashboard, replay: bool) -> None:
    Page(doc, dashboard.feeds, dashboard.where, replay)
