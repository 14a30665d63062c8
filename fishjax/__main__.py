"""`python -m fishjax ...`: the same as the `fishjax` command."""

import sys

from fishjax.runtime import catch_ctrl_c

catch_ctrl_c()  # before the imports below: a Ctrl-C while they run is not lost

try:
    from fishjax.cli import main
except KeyboardInterrupt:  # Ctrl-C while Python is still importing: no traceback either
    print("fishjax: stopped (Ctrl-C)", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
