"""Belt-drive plant simulator node (belt_plant).

Integrates the torsion model in real time (or lockstep) and publishes the joint state.
"""
