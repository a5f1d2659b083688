import sys

from curvelab.cli import main

sys.exit(main())
