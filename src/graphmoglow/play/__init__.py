"""`graphmoglow play`: steer the character live in a browser page, and inspect gap fills.

Where it sits: an interactive front on the package, beside `graphmoglow.viz` (which renders
files offline).  `server` is the web server and the job (`PlayConfig`, `serve`), `session`
one client's stream and messages, `engine` the per-client live generator (the model's
``sample_step`` at batch 1 under a steered control), `fillview` what the page's fill
inspector shows, and ``static/`` the page itself (plain ES modules; three.js comes from npm
at build time, ``./setup.sh`` copies it into ``static/vendor/``).
"""

from .engine import LiveGenerator, Steer, SteerLimits
from .server import PlayConfig, PlayServer, serve

__all__ = ["LiveGenerator", "PlayConfig", "PlayServer", "Steer", "SteerLimits", "serve"]
