import sys

from feswarm.cli import main

sys.exit(main())
