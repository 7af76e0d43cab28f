"""`dscvf-gcs` command line (ARCHITECTURE.md "Interfaces")."""
from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("dscvf-gcs: the ground station is not available yet (issue 4).", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
