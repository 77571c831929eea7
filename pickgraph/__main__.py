from pickgraph.cli import main

raise SystemExit(main())
