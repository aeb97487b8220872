from reverse_rl.cli import main
import sys
sys.exit(main())
