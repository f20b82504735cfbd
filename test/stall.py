"""Run a node executable with a stall patched in, for the SIGTERM tests (test_sigterm.py).

    python test/stall.py MODE MODULE [--ros-args ...]

MODE ``load``: every experiment-file load blocks forever (a config that never finishes loading).
MODE ``tick``: once the file named by ``$STALL_TRIGGER`` exists, the controllers' control tick (formation host, or a
single follower/leader node) and the mocks' loop step block forever (a starved loop).
Each stall writes ``STALL: <what>`` to stderr once when it begins.
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from typing import Any


def _block(what: str) -> None:
    print(f"STALL: {what}", file=sys.stderr, flush=True)
    while True:
        time.sleep(0.2)  # a Python-level wait: signals are delivered, nothing else happens


def _patch_load() -> None:
    import bpe_quadrotor_ros.config.yaml_loader as yaml_loader
    import bpe_quadrotor_ros.ros.params as node_params

    def stuck_load(*args: Any, **kwargs: Any) -> Any:
        _block("loading")

    yaml_loader.load_config = stuck_load  # type: ignore[assignment]
    node_params.load_config = stuck_load  # type: ignore[assignment]
    try:
        import bpe_quadrotor_ros.nodes.formation as formation
        formation.load_config = stuck_load  # type: ignore[assignment]
    except ImportError:
        pass


def _patch_tick() -> None:
    trigger = os.environ["STALL_TRIGGER"]
    import bpe_quadrotor_ros.mock.fleet_node as mock_fleet
    import bpe_quadrotor_ros.nodes.agent_node as agent_node

    def stalling(original: Any, what: str) -> Any:
        def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
            if os.path.exists(trigger):
                _block(what)
            return original(self, *args, **kwargs)
        return wrapper

    # every controller tick, a follower/leader process's and the formation host's (tick_and_answer calls it)
    agent_node.AgentNode.tick = stalling(agent_node.AgentNode.tick, "tick")  # type: ignore[method-assign]
    mock_fleet.MockFleetNode.step = stalling(mock_fleet.MockFleetNode.step, "step")  # type: ignore[method-assign]


def main() -> None:
    mode, module, *rest = sys.argv[1:]
    {"load": _patch_load, "tick": _patch_tick}[mode]()
    sys.argv = [module, *rest]
    importlib.import_module(module).main()  # the patched module's own main (runpy would load a second copy)


if __name__ == "__main__":
    main()
