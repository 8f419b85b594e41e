from feswarm.cli import run

run()
