"""The application: tasks, executors, runner, results store, output folder, command line."""
