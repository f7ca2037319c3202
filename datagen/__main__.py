"""`python -m datagen ...` = the `datagen` command."""

import sys

from .cli import main

sys.exit(main())
