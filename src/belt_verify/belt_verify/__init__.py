"""The verification harness of beltdrive: the fault cases (belt_faults) by family and the soak."""
