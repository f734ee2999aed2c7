"""`wiprig dashboard`: a rig's run on a page in the browser, live over Zenoh or replayed from
its record. The page only reads: nothing here sends anything to a rig.

The modules, in the order the data flows through them:

    live.py      the Zenoh session; `Directory` finds the rigs by their liveliness tokens and
                 fills one `RigFeed` per rig from its telemetry keys
    replay.py    `Replay`: a run record read once (RunReader) into the same kind of feed
    feed.py      `Feed`, what both are to a page: buffers, events, setup, the status line
    buffers.py   `Rolling`: the bounded, thread-safe columns the feeds fill and the pages read
    events.py    what an event means to the page: its kind, its colour, the state it leaves
    signals.py   from the rig's numbers to what the plots draw: units, references
    plots.py     the time plots and the controller's internals, each group on one time axis
    frames.py    axis ranges the server sets and moves seldom (the time plots' y, the top view)
    status.py    the status line, drawn on a canvas
    robot.py     the picture of the robot: a side view at its tilt, a top view of its path
    page.py      one browser tab: its layout and the tick that brings it up to date
    template.py  the page's HTML: Bokeh's, and a script that makes BokehJS restyle less
    server.py    the Bokeh server that serves a page to each tab

And to look at a page from outside, as its reader does:

    probe.py     a headless browser on a page, a `wiprig` process, the rig's plant samples
    bench.py     `wiprig bench --dashboard`: how far behind a real-time rig the page is

Only `rig.cli.dashboard` and `rig.cli.bench` import this package (and the tests, its probe).
"""

from rig.errors import WiprigError


class DashboardError(WiprigError, RuntimeError):
    """The dashboard cannot start: a port in use, nothing at --connect, not a run record."""
