"""MuJoCo stand-in for a UR3 cell: UR3 arm, FT300 sensor, gripper, wrist camera, five peg/hole shapes, scripted teacher, and a bridge node on the UR driver's topics."""
