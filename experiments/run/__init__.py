"""The run machinery: configs, run folders (store), the stage runner, executors, the table
schema, where objects come from, and the errors every command maps to an exit code."""
