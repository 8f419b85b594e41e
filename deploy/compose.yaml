# One feswarm run in containers: a Zenoh router, the plant, one container per UAV, the monitor
# (and, for coverage, the density driver), started with the same CLI as by hand, every one
# authenticated (its own user and password; the router's access control lets each put only
# its own keys). From the repository root, the swarm's credentials first (once; deploy/keys/
# is git-ignored), then the run:
#
#   feswarm keys --scenario formation --out deploy/keys --seen-as /keys
#   podman-compose -f deploy/compose.yaml up --exit-code-from monitor     # formation
#   podman-compose -f deploy/compose.yaml down
#   podman-compose --env-file deploy/coverage.env -f deploy/compose.yaml up --exit-code-from monitor
#
# The image: `podman-compose -f deploy/compose.yaml build` (or `docker compose ... build`);
# where pip needs a local CA and no registry is reachable, build it as shared/CONTAINERS.md
# shows (`podman build ... -t localhost/feswarm:dev .`): `up` uses an existing image as is.
# (`docker compose` reads the same file.) Results land in $FESWARM_RESULTS (default
# results/compose/ at the repository root). Variables, all optional:
#
#   FESWARM_SCENARIO  scenario name in deploy/scenarios/ (mounted) or a path in the container
#   FESWARM_AGENTS    number of agent containers (= the scenario's vehicle count)
#   FESWARM_IDS       which ids they fly, comma-separated, in replica order (default: the
#                     scenario's [[vehicles]] in file order)
#   FESWARM_ARGS      overrides passed to every process alike, e.g. "--duration 10"
#   FESWARM_RESULTS   host folder for the monitor's results
#   FESWARM_KEYS_DIR  host folder of `feswarm keys ... --seen-as /keys` (default deploy/keys).
#                     Each container mounts only its own file (and compose.json5, the
#                     helper's); the agent replicas share agents/, every agent's and no other
#   FESWARM_IMAGE     the image (default localhost/feswarm:dev, built from deploy/Dockerfile)
#   FESWARM_BASE      base image of that build (default python:3.11-slim)
#   COMPOSE_PROFILES  "coverage" adds the density service (deploy/coverage.env sets it)
#
# One `agent` service, scaled to $FESWARM_AGENTS replicas. podman-compose (1.x) honours
# `deploy.replicas` only together with `deploy.mode: replicated` (or `scale:`, or
# `up --scale agent=N`). Neither it nor Docker Compose tells a replica its number (the
# hostname is the container id), so deploy/compose_entry.py ranks the agent containers'
# hostnames over the router (a liveliness token each) and replica n flies the n-th id.
# Overrides go in through the environment ($FESWARM_ARGS, split by compose_entry.py):
# podman-compose splits a string `command` into words before it substitutes variables, so
# "${FESWARM_ARGS}" in a command would reach feswarm as a single argument.
# The router's health check is declared, but podman < 4.6 cannot wait for it (podman-compose
# then ignores `condition: service_healthy` with a warning) and without systemd podman does
# not run it on a timer; neither matters: every client waits for the router by itself.
# `up --exit-code-from monitor` stops every container as soon as any one exits. The plant,
# the agents and the density driver therefore stay up after the run until the monitor has
# gone (compose_entry.py), so the monitor exits first and its exit code is the run's. An
# agent that fails also ends such a run at once; its `restart: on-failure` policy acts in
# detached runs (`up -d`).

name: feswarm

x-feswarm: &feswarm
  image: ${FESWARM_IMAGE:-localhost/feswarm:dev}   # built by the router service's `build`
  environment:
    FESWARM_SCENARIOS: /scenarios
    FESWARM_IDS: ${FESWARM_IDS:-}
    FESWARM_AGENTS: ${FESWARM_AGENTS:-5}
    FESWARM_ARGS: ${FESWARM_ARGS:-}
    FESWARM_KEYS: /keys
    PYTHONUNBUFFERED: "1"
  stop_grace_period: 15s
  depends_on:
    router:
      condition: service_healthy

services:
  router:
    image: ${FESWARM_IMAGE:-localhost/feswarm:dev}
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      args:
        BASE: ${FESWARM_BASE:-python:3.11-slim}
        PIP_CERT: ${FESWARM_PIP_CERT:-}
        PIP_INDEX_URL: ${FESWARM_PIP_INDEX_URL:-}
    command: feswarm router --listen tcp/0.0.0.0:7447 --zenoh-config /keys/router.json5
    volumes:
      - ${FESWARM_KEYS_DIR:-./keys}/router.json5:/keys/router.json5:ro
      - ${FESWARM_KEYS_DIR:-./keys}/credentials.txt:/keys/credentials.txt:ro
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), 1).close()"]
      interval: 2s
      timeout: 2s
      retries: 30
      start_period: 2s
    restart: on-failure
    stop_grace_period: 15s

  monitor:
    <<: *feswarm
    command: >-
      python /opt/feswarm/compose_entry.py monitor --scenario ${FESWARM_SCENARIO:-formation}
      --out /results --connect tcp/router:7447
    volumes:
      - ./scenarios:/scenarios:ro
      - ${FESWARM_KEYS_DIR:-./keys}/clients/compose.json5:/keys/clients/compose.json5:ro
      - ${FESWARM_KEYS_DIR:-./keys}/clients/monitor.json5:/keys/clients/monitor.json5:ro
      - ${FESWARM_RESULTS:-../results/compose}:/results

  plant:
    <<: *feswarm
    command: >-
      python /opt/feswarm/compose_entry.py plant --scenario ${FESWARM_SCENARIO:-formation}
      --connect tcp/router:7447
    volumes:
      - ./scenarios:/scenarios:ro
      - ${FESWARM_KEYS_DIR:-./keys}/clients/compose.json5:/keys/clients/compose.json5:ro
      - ${FESWARM_KEYS_DIR:-./keys}/clients/plant.json5:/keys/clients/plant.json5:ro

  agent:
    <<: *feswarm
    command: >-
      python /opt/feswarm/compose_entry.py agent --scenario ${FESWARM_SCENARIO:-formation}
      --connect tcp/router:7447
    volumes:
      - ./scenarios:/scenarios:ro
      - ${FESWARM_KEYS_DIR:-./keys}/clients/compose.json5:/keys/clients/compose.json5:ro
      - ${FESWARM_KEYS_DIR:-./keys}/agents:/keys/agents:ro
    deploy:
      mode: replicated
      replicas: ${FESWARM_AGENTS:-5}
    restart: on-failure:3

  density:
    <<: *feswarm
    profiles: [coverage]
    command: >-
      python /opt/feswarm/compose_entry.py density --scenario ${FESWARM_SCENARIO:-coverage}
      --connect tcp/router:7447
    volumes:
      - ./scenarios:/scenarios:ro
      - ${FESWARM_KEYS_DIR:-./keys}/clients/compose.json5:/keys/clients/compose.json5:ro
      - ${FESWARM_KEYS_DIR:-./keys}/clients/density.json5:/keys/clients/density.json5:ro
