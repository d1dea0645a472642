from forestdata.cli import run

run()
