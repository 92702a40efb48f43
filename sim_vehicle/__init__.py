"""fxt: sim_vehicle package."""
