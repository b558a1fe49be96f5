"""Camera backends behind one interface (`base.Camera`): the simulated camera now, Aravis next."""
