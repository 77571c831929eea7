# A fleet on one Docker host: a redundant pair of zenoh routers and two planner instances.
#
#   docker compose up -d
#   pickgraph info --all --mode client --connect tcp/127.0.0.1:7447 --connect tcp/127.0.0.1:7448
#   pickgraph decide --scene pickgraph/examples/stacks_18.json \
#       --mode client --connect tcp/127.0.0.1:7447 --connect tcp/127.0.0.1:7448
#
# Each instance is attached to both routers and each router links to the other, so stopping any
# one container (docker compose stop router-a, ... alpha) leaves every client able to reach the
# rest. The routers' ports are published on the host's loopback only; for TLS, passwords and
# access control, mount the files of `pickgraph serve --init-security DIR` and pass --zenoh-config
# (README: Deploying a fleet). Pushed models are kept in each instance's volume (--model-store).

x-instance: &instance
  image: pickgraph
  build: .
  depends_on: [router-a, router-b]
  restart: unless-stopped
  stop_grace_period: 5s

services:
  router-a:
    image: pickgraph
    build: .
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--connect", "tcp/router-b:7447"]
    ports: ["127.0.0.1:7447:7447"]
    restart: unless-stopped
    stop_grace_period: 5s

  router-b:
    image: pickgraph
    build: .
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--connect", "tcp/router-a:7447"]
    ports: ["127.0.0.1:7448:7447"]
    restart: unless-stopped
    stop_grace_period: 5s

  alpha:
    <<: *instance
    command:
      - serve
      - --mode=client
      - --connect=tcp/router-a:7447
      - --connect=tcp/router-b:7447
      - --instance=alpha
      - --accept-models
      - --model-store=/var/lib/pickgraph/models
    volumes: ["alpha-models:/var/lib/pickgraph/models"]
    healthcheck:
      test: ["CMD", "pickgraph", "info", "--instance=alpha", "--mode=client",
             "--connect=tcp/router-a:7447", "--connect=tcp/router-b:7447"]
      interval: 30s
      timeout: 10s
      start_period: 30s

  beta:
    <<: *instance
    command:
      - serve
      - --mode=client
      - --connect=tcp/router-a:7447
      - --connect=tcp/router-b:7447
      - --instance=beta
      - --accept-models
      - --model-store=/var/lib/pickgraph/models
    volumes: ["beta-models:/var/lib/pickgraph/models"]
    healthcheck:
      test: ["CMD", "pickgraph", "info", "--instance=beta", "--mode=client",
             "--connect=tcp/router-a:7447", "--connect=tcp/router-b:7447"]
      interval: 30s
      timeout: 10s
      start_period: 30s

volumes:
  alpha-models:
  beta-models:
