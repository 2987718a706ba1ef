# rangeswarm across containers (docs/deploy.md): one image, roles channel / agent / viz.
#
#   SWARM_RUN=demo docker compose up                    # all on one host, 4 agents
#   SWARM_AGENTS=10 SWARM_SCENARIO=/scenarios/mine.toml docker compose up
#   SWARM_AGENTS=4 SWARM_AGENTS_PER_CONTAINER=250 SWARM_SCENARIO=/scenarios/n1000.toml \
#     docker compose up                                 # 1000 agents in 4 containers
#
# Other hosts run only agents against the channel host's published port:
#   SWARM_CONNECT=tcp/<channel-host>:7447 SWARM_AGENT_ID_OFFSET=4 SWARM_AGENTS=4 \
#     docker compose up --no-deps agents
#
# Every setting is an environment variable with a default; nothing else differs per host.

x-image: &image
  image: ${SWARM_IMAGE:-rangeswarm:latest}
  build: .
  init: true
  volumes:
    - ${SWARM_SCENARIOS:-./scenarios}:/scenarios:ro
    - runs:/runs

x-env: &env
  SWARM_RUN: ${SWARM_RUN:-run}
  SWARM_SCENARIO: ${SWARM_SCENARIO:-/scenarios/paper.toml}
  SWARM_CONNECT: ${SWARM_CONNECT:-tcp/channel:7447}
  SWARM_ZENOH_CONFIG: ${SWARM_ZENOH_CONFIG:-}
  # the run's master key, shared by the services: every message carries a tag made with
  # it (SWARM_RUN_KEY=$(openssl rand -hex 32); unset: messages are not authenticated)
  RANGESWARM_RUN_KEY: ${SWARM_RUN_KEY:-}

services:
  channel:
    <<: *image
    command: ["channel"]
    environment:
      <<: *env
      SWARM_LISTEN: ${SWARM_LISTEN:-tcp/0.0.0.0:7447}
      # this file runs a viz service: the clock waits for its ready token (0 without viz)
      SWARM_WAIT_VIZ: ${SWARM_WAIT_VIZ:-1}
    ports:
      - "${SWARM_ROUTER_PORT:-7447}:7447"

  agents:
    <<: *image
    command: ["agent"]
    environment:
      <<: *env
      SWARM_AGENT_ID: ${SWARM_AGENT_ID:-}
      SWARM_AGENT_ID_OFFSET: ${SWARM_AGENT_ID_OFFSET:-0}
      SWARM_AGENTS_PER_CONTAINER: ${SWARM_AGENTS_PER_CONTAINER:-1}
    deploy:
      replicas: ${SWARM_AGENTS:-4}
    depends_on:
      - channel

  viz:
    <<: *image
    command: ["viz"]
    environment:
      <<: *env
    depends_on:
      - channel

volumes:
  runs: {}
