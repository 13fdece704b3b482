"""Visiting order of a batch of beams: an open travelling-salesperson path (OR-Tools)."""

from __future__ import annotations

import numpy as np

from swarm.errors import require

_SCALE = 1000.0


def tsp_order(start_cost: np.ndarray, cost: np.ndarray, solution_limit: int = 100) -> list[int]:
    """Order of the points that minimises the cost of an open path from the current position.

    Parameters
    ----------
    start_cost : (n,) float
        Cost from the vehicles' current position to each point (e.g. seconds).
    cost : (n, n) float
        Cost from point i to point j.
    solution_limit : int
        Local search stops after this many improving solutions. A count, not a time
        limit, so the order (and with it the whole run) stays deterministic; it bounds the
        cube pattern's 801-point tours to about 2 s at a few per cent above the local optimum.

    Returns
    -------
    list of int
        A permutation of ``range(n)``.
    """
    cs = require("ortools.constraint_solver.pywrapcp")
    pywrapcp, routing_enums_pb2 = cs, require("ortools.constraint_solver.routing_enums_pb2")
    n = len(start_cost)
    if n <= 1:
        return list(range(n))
    full = np.zeros((n + 2, n + 2))
    full[0, 1:n + 1] = start_cost
    full[1:n + 1, 1:n + 1] = cost
    # node n+1 is the free end of the open path: reaching it costs nothing
    full = np.rint(np.nan_to_num(full, posinf=1e9) * _SCALE).astype(np.int64).tolist()
    manager = pywrapcp.RoutingIndexManager(n + 2, 1, [0], [n + 1])
    routing = pywrapcp.RoutingModel(manager)

    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(full))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.solution_limit = solution_limit
    solution = routing.SolveWithParameters(params)
    if solution is None:
        return list(range(n))
    order, index = [], routing.Start(0)
    while not routing.IsEnd(index):
        node = manager.IndexToNode(index)
        if 1 <= node <= n:
            order.append(node - 1)
        index = solution.Value(routing.NextVar(index))
    return order
