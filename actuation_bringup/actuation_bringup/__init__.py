"""Launch files of the whole system (share/actuation_bringup/launch): see README, "Starting the system"."""
