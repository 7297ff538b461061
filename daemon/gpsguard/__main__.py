import sys

from gpsguard.cli import main

sys.exit(main())
