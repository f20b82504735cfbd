"""Follower node: flies the bearing-based formation law for one vehicle (see ``agent_node`` for topics).

Run: ``python -m bpe_quadrotor_ros.nodes.follower --ros-args -p id:=2 [-p config_file:=<path>]``.
"""

from __future__ import annotations

from collections.abc import Sequence

from bpe_quadrotor_ros.nodes.agent_host import main_for


def main(args: Sequence[str] | None = None) -> None:
    """Console entry point ``follower``."""
    main_for("follower", args)


if __name__ == "__main__":
    main()
