"""Leader node: tracks its desired trajectory, announces the shared start, offers land-all (see ``agent_node``).

Run: ``python -m bpe_quadrotor_ros.nodes.leader --ros-args -p id:=1 [-p config_file:=<path>]``.
"""

from __future__ import annotations

from collections.abc import Sequence

from bpe_quadrotor_ros.nodes.agent_host import main_for


def main(args: Sequence[str] | None = None) -> None:
    """Console entry point ``leader``."""
    main_for("leader", args)


if __name__ == "__main__":
    main()
