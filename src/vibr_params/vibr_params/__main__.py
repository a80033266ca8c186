"""``python -m vibr_params module:Class path``: writes a node's YAML defaults from its dataclass."""

from vibr_params import main

raise SystemExit(main())
