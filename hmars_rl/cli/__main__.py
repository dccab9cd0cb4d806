import sys

from hmars_rl.cli.main import main

sys.exit(main())
