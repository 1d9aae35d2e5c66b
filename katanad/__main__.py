import sys

from katanad.cli import main

sys.exit(main())
