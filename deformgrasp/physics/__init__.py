"""Physics trials of grasps in pybullet: grippers, the object body, the trial protocol.

Owns: building a free-floating gripper and a dynamic object from convex hulls in a pybullet
world (DIRECT, no GUI), and running one grasp trial to an outcome word. Imports numpy,
pybullet, trimesh and `deformgrasp.geometry` only: it knows nothing of tables, stages or the
pipeline (the `grasp_sim` stage is the glue).

Modules: `world` (a pybullet client and its solver settings), `grippers` (the parallel jaw of
the grasps stage and the Franka Panda hand, and the grasp-pose-to-gripper-base transform),
`body` (the object from its CoACD hulls with the watertight mesh's mass and inertia), `trial`
(the protocol and the outcome classification).
"""
