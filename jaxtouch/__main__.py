import sys

from jaxtouch.cli import main

sys.exit(main())
