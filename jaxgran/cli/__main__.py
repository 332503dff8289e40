import sys

from jaxgran.cli import main

sys.exit(main())
