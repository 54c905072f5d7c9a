"""MuJoCo simulator node of the IMPLANT stack (Hopper, HalfCheetah, Walker2d), lockstep or real time."""
