from warp.cli import main

raise SystemExit(main())
