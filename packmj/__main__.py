import sys

from packmj.cli import main

sys.exit(main())
