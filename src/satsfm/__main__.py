import sys

from satsfm.cli import main

sys.exit(main())
