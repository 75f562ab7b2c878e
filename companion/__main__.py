from companion.cli import main

# Guarded: the planner's worker process (multiprocessing "spawn") re-imports the main module.
if __name__ == "__main__":
    main()
