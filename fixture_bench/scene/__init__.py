"""The scene's primitives: fixtures (spec, pose spaces, frames, builder, validation, schedules), the potential field,
the robot and its controllers (IK and compliant), procedural meshes and their coacd cache, the Vulkan check."""
