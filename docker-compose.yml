# A distributed run across containers: a pinned eclipse/zenoh router with a mounted config, the
# orchestrator and six agents of the paper's scenario, all from the project's own image.
#
#   docker-compose up --build --abort-on-container-exit orchestrator
#
# Every command below is checked by tests/runtime/test_deploy.py against the real CLI.
version: "3.8"

x-run: &run
  image: cpih-net:latest
  build: .
  depends_on:
    router:
      condition: service_started
    keys:
      condition: service_completed_successfully
  volumes:
    - keys:/keys:ro
    - ./examples:/app/examples:ro

services:
  router:
    image: eclipse/zenoh:1.10.2  # pinned: the Zenoh release of the Python wheel
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh-router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  keys:
    image: cpih-net:latest
    build: .
    user: root
    command: ["orchestrate", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--keys", "/keys", "--init-keys", "--out", "/tmp/unused"]
    volumes:
      - keys:/keys

  orchestrator:
    <<: *run
    user: root
    command: ["orchestrate", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys", "--out", "/results",
              "--progress"]
    volumes:
      - keys:/keys:ro
      - ./examples:/app/examples:ro
      - ./results:/results

  agent-0:
    <<: *run
    command: ["agent", "--id", "0", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
  agent-1:
    <<: *run
    command: ["agent", "--id", "1", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
  agent-2:
    <<: *run
    command: ["agent", "--id", "2", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
  agent-3:
    <<: *run
    command: ["agent", "--id", "3", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
  agent-4:
    <<: *run
    command: ["agent", "--id", "4", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
  agent-5:
    <<: *run
    command: ["agent", "--id", "5", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]

volumes:
  keys:
