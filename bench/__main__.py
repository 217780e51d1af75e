"""`make bench` / `python -m bench`: run the offline solver benchmark (cruise 75^2 and 201^2)."""
import runpy
import os

runpy.run_path(os.path.join(os.path.dirname(os.path.abspath(__file__)), "march_vs_global.py"), run_name="__main__")
