"""Examples of bringing your own road, controller or car to the testbed."""
