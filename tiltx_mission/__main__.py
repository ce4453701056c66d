from tiltx_mission.cli import main

raise SystemExit(main())
