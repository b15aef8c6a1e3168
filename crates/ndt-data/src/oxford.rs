//! The Oxford RobotCar benchmark: layouts, splits, sets, raw runs.
