"""`python -m pickplace`: the same as the `pickplace` command."""

import sys

from pickplace.cli.main import main

sys.exit(main())
