import sys

from egoloc.cli import main

sys.exit(main())
