"""Launch files, configs and the demo orchestrator of beltdrive."""
