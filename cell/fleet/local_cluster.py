"""A Ray cluster on this machine's loopback, for trying the fleet executor and for its tests:
`python -m cell.fleet.local_cluster --workers 2` starts a head (no CPUs of its own, like a real
cluster's head) and worker nodes, prints `address=HOST:PORT` and runs until it is stopped (SIGTERM
or Ctrl-C), when it shuts the nodes down. Every node is a process group of its own under this one."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}  # Ray's switch to keep every node on 127.0.0.1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=1, help="worker nodes")
    parser.add_argument("--worker-cpus", type=int, default=2, help="CPUs each worker node offers")
    parser.add_argument("--worker-gpus", type=int, default=0)
    args = parser.parse_args(argv)
    os.environ.update(LOOPBACK_ENV)
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, connect=False,
                      head_node_args={"num_cpus": 0, "include_dashboard": False, "node_ip_address": "127.0.0.1"})
    for _ in range(args.workers):
        cluster.add_node(num_cpus=args.worker_cpus, num_gpus=args.worker_gpus)
    cluster.wait_for_nodes()
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    print(f"address={cluster.address}", flush=True)
    try:
        stop.wait()
    finally:
        cluster.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
