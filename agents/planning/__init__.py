"""Global path planners: voxel map, A*, RRT*, prioritised space-time A* for several drones.

World frame, metres, seconds. Typical use:

    grid = OccupancyGrid.from_obstacles(bounds, obstacles, resolution_m=0.05, inflate_m=radius + margin)
    result = astar(grid, start_m, goal_m)
    if result.ok:
        reference = polyline_reference(shorten(grid, result.waypoints_m), v_max, a_max, dt)

For several drones, `SpaceTimePlanner(grid, dt_s=resolution / v_max, ...)`.plan(...) per drone, in
priority order, then `spacetime_reference` (or `result_reference`) so each drone keeps to its times.
"""

from agents.planning.astar import STATUSES, PlanResult, astar, path_length_m, shorten
from agents.planning.grid import (
    OBSTACLE_KINDS,
    OccupancyGrid,
    OutOfBounds,
    distance_to_box,
    distance_to_cylinder,
    distance_to_sphere,
    obstacle_distance,
)
from agents.planning.rrtstar import RRTStar, rrt_star
from agents.planning.spacetime import SpaceTimePlanner, result_reference, safety_ball_offsets, spacetime_reference

__all__ = [
    "OBSTACLE_KINDS",
    "STATUSES",
    "OccupancyGrid",
    "OutOfBounds",
    "PlanResult",
    "RRTStar",
    "SpaceTimePlanner",
    "astar",
    "distance_to_box",
    "distance_to_cylinder",
    "distance_to_sphere",
    "obstacle_distance",
    "path_length_m",
    "result_reference",
    "rrt_star",
    "safety_ball_offsets",
    "shorten",
    "spacetime_reference",
]
