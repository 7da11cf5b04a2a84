from latency.cli import main

raise SystemExit(main())
