"""python -m conefmu.cli: the `conefmu` command without the installed script."""

import sys

from conefmu.cli import main

sys.exit(main())
