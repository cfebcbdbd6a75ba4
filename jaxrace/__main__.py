"""`python -m jaxrace` is the `jaxrace` command."""

import sys

from jaxrace.cli import main

sys.exit(main())
