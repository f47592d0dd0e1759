"""The planners a closed-loop run compares: a trained checkpoint (``model_planner``) and the
reference planners every table is read against (``expert``, ``constant-velocity``, ``idm``)."""
