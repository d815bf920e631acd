# A distributed run across containers: a pinned eclipse/zenoh router with a mounted config, the
# orchestrator and six agents of the paper's scenario, all from the project's own image.
#
#   docker-compose up --build --abort-on-container-exit orchestrator
#
# Keys: the `keys` service writes one bundle per participant (docs/protocol.md, section 7),
# each into its own volume (keys-orchestrator, keys-0 .. keys-5), owned by the image's user
# (uid 1000); every other service mounts only its own bundle, read-only, at /keys. No
# container can read another participant's private key.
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
              "--keys", "/keys", "--init-keys", "--key-owner", "1000:1000",
              "--out", "/tmp/unused"]
    volumes:
      - keys-orchestrator:/keys/orchestrator
      - keys-0:/keys/0
      - keys-1:/keys/1
      - keys-2:/keys/2
      - keys-3:/keys/3
      - keys-4:/keys/4
      - keys-5:/keys/5

  orchestrator:
    <<: *run
    user: root
    command: ["orchestrate", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys", "--out", "/results",
              "--progress"]
    volumes:
      - keys-orchestrator:/keys:ro
      - ./examples:/app/examples:ro
      - ./results:/results

  agent-0:
    <<: *run
    command: ["agent", "--id", "0", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
    volumes:
      - keys-0:/keys:ro
      - ./examples:/app/examples:ro

  agent-1:
    <<: *run
    command: ["agent", "--id", "1", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
    volumes:
      - keys-1:/keys:ro
      - ./examples:/app/examples:ro

  agent-2:
    <<: *run
    command: ["agent", "--id", "2", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
    volumes:
      - keys-2:/keys:ro
      - ./examples:/app/examples:ro

  agent-3:
    <<: *run
    command: ["agent", "--id", "3", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
    volumes:
      - keys-3:/keys:ro
      - ./examples:/app/examples:ro

  agent-4:
    <<: *run
    command: ["agent", "--id", "4", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
    volumes:
      - keys-4:/keys:ro
      - ./examples:/app/examples:ro

  agent-5:
    <<: *run
    command: ["agent", "--id", "5", "examples/paper/paper.toml", "--run-id", "compose-paper",
              "--connect", "tcp/router:7447", "--keys", "/keys"]
    volumes:
      - keys-5:/keys:ro
      - ./examples:/app/examples:ro

volumes:
  keys-orchestrator:
  keys-0:
  keys-1:
  keys-2:
  keys-3:
  keys-4:
  keys-5:
