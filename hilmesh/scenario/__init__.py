"""HIL tests as code: scenario files, run on a rig and judged on its recording (`hilmesh test`)."""
