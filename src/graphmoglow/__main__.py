"""`python -m graphmoglow` is the `graphmoglow` command."""

import sys

from .cli import main

sys.exit(main())
