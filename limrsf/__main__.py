from limrsf.cli import main

raise SystemExit(main())
