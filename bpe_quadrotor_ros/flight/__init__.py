"""Flight tools: which processes a flight starts (``launch_plan``), starting and stopping them (``runner``),
recording (``recorder``), the report (``report``) and the ``fly`` command line (``fly_cli``). No control logic."""
