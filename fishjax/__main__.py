"""`python -m fishjax ...`: the same as the `fishjax` command."""

import sys

try:
    from fishjax.cli import main
except KeyboardInterrupt:  # Ctrl-C while Python is still importing: no traceback either
    print("fishjax: stopped (Ctrl-C)", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
