"""belt_control: the controller manager (one process, one loop thread, no DDS in the loop)."""
