"""The micro side: fibril networks, laws, equilibrium, averaging. numpy/scipy only."""
