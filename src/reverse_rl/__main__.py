import sys

from reverse_rl.cli import main

sys.exit(main())
