import sys

from verification.runner import main

sys.exit(main())
