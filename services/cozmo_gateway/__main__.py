"""``python -m services.cozmo_gateway``: one robot's gateway on a router, outside a launched run (``main.main``)."""

from .main import main

raise SystemExit(main())
