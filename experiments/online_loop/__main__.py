from experiments.online_loop.study import main

raise SystemExit(main())
