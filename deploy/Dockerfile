# The feswarm image: one image for every process of a run (router, plant, agent, monitor,
# density); compose picks the process by the command. Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t localhost/feswarm:dev .
#
# BASE is any Debian-like image: python:3.11-slim (default) has Python; a bare Debian
# (e.g. the debootstrap image of shared/CONTAINERS.md) gets python3 + venv from apt-get.
# PIP_CERT: a CA bundle, visible inside the build, that pip must trust (machines behind
# a TLS-intercepting proxy; mount it with `podman build -v HOST.crt:/etc/ssl/certs/host-ca.crt:ro`).
# PIP_INDEX_URL: another package index. Both empty by default.
ARG BASE=python:3.11-slim
FROM ${BASE}

ARG PIP_CERT=
ARG PIP_INDEX_URL=
ENV PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PATH=/opt/feswarm/venv/bin:$PATH

# Python only when the base lacks it (python:3.11-slim has it; a bare Debian does not).
RUN if ! command -v python3 >/dev/null 2>&1; then \
        apt-get update \
        && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
           python3 python3-venv ca-certificates \
        && rm -rf /var/lib/apt/lists/*; \
    fi \
    && python3 -m venv /opt/feswarm/venv

# Dependencies first, from pyproject.toml alone: a code change does not reinstall them.
COPY pyproject.toml /opt/feswarm/src/
RUN cd /opt/feswarm/src \
    && python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
    && PIP_CERT="${PIP_CERT}" PIP_INDEX_URL="${PIP_INDEX_URL}" \
       sh -c '[ -n "$PIP_CERT" ] || unset PIP_CERT; [ -n "$PIP_INDEX_URL" ] || unset PIP_INDEX_URL; \
              pip install --upgrade pip setuptools wheel && pip install -r /tmp/requirements.txt' \
    && rm /tmp/requirements.txt

# What `pip install .` needs, and nothing else (tests/test_install.py installs exactly these):
# the shipped scenarios are package data (feswarm.scenarios = deploy/scenarios).
COPY README.md /opt/feswarm/src/
COPY feswarm /opt/feswarm/src/feswarm
COPY agents /opt/feswarm/src/agents
COPY plant /opt/feswarm/src/plant
COPY bridge /opt/feswarm/src/bridge
COPY deploy/scenarios /opt/feswarm/src/deploy/scenarios
RUN cd /opt/feswarm/src \
    && PIP_CERT="${PIP_CERT}" PIP_INDEX_URL="${PIP_INDEX_URL}" \
       sh -c '[ -n "$PIP_CERT" ] || unset PIP_CERT; [ -n "$PIP_INDEX_URL" ] || unset PIP_INDEX_URL; \
              pip install --no-deps --no-build-isolation .' \
    && rm -rf /opt/feswarm/src/build \
    && cd / && feswarm --version && feswarm --help >/dev/null

# The compose helper. The shipped scenarios come with the package; compose mounts
# deploy/scenarios at /scenarios and puts that first ($FESWARM_SCENARIOS).
COPY deploy/compose_entry.py /opt/feswarm/compose_entry.py
WORKDIR /opt/feswarm
CMD ["feswarm", "--help"]
