"""Running a task, in process or against a robot over Zenoh, and its report."""
