"""The designed identification input (belt_excitation) as a guarded command source."""
