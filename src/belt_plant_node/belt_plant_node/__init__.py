"""Belt-drive plant simulator node (belt_plant): integrates the torsion model in real time and publishes the joint state."""
