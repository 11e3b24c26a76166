import sys

from criteria.cli import main

sys.exit(main())
