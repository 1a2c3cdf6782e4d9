"""The benchmarks of ``tendon-arm bench``, every figure beside a baseline from the same
run: one pure module per section (no rclpy), ``ros/`` for the sections' halves that run
nodes over DDS, and ``suite`` (the sections, the table, ``docs/benchmarks.md``)."""
