import sys

from srtorch.cli import main

sys.exit(main())
