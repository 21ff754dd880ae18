# A run of pcm around a Zenoh router, every service in its own container.
#
#   python -m services.security --agents agent1 agent2 --out compose/zenoh   # once: fresh credentials
#   docker compose --env-file compose/zenoh/credentials.env -f compose/docker-compose.yml up
#
# Agents on other hosts: run the same image there with --connect tcp/<router host>:7447 (see README.md).
x-pcm: &pcm
  build: { context: .., dockerfile: compose/Dockerfile }
  image: pcm:latest
  depends_on: [router]
  volumes: ["./runs:/runs"]

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    ports: ["7447:7447"]
    volumes:
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
      - ./zenoh/credentials.txt:/etc/zenoh/credentials.txt:ro

  recorder:
    <<: *pcm
    command: ["run", "${SCENARIO:-situation1}", "--condition", "${CONDITION:-dp3}", "--seed", "${SEED:-0}",
              "--run-id", "${RUN_ID:-compose}", "--out", "/runs/${RUN_ID:-compose}",
              "--service", "recorder", "--connect", "tcp/router:7447",
              "--user", "recorder", "--password", "${RECORDER_PASSWORD}"]

  perception:
    <<: *pcm
    command: ["run", "${SCENARIO:-situation1}", "--condition", "${CONDITION:-dp3}", "--seed", "${SEED:-0}",
              "--run-id", "${RUN_ID:-compose}", "--out", "/runs/${RUN_ID:-compose}",
              "--service", "perception", "--connect", "tcp/router:7447",
              "--user", "perception", "--password", "${PERCEPTION_PASSWORD}"]

  world:
    <<: *pcm
    command: ["run", "${SCENARIO:-situation1}", "--condition", "${CONDITION:-dp3}", "--seed", "${SEED:-0}",
              "--run-id", "${RUN_ID:-compose}", "--out", "/runs/${RUN_ID:-compose}",
              "--service", "world", "--connect", "tcp/router:7447",
              "--user", "world", "--password", "${WORLD_PASSWORD}"]

  agent1:
    <<: *pcm
    command: ["run", "${SCENARIO:-situation1}", "--condition", "${CONDITION:-dp3}", "--seed", "${SEED:-0}",
              "--run-id", "${RUN_ID:-compose}", "--out", "/runs/${RUN_ID:-compose}",
              "--service", "agent", "--agent", "agent1", "--connect", "tcp/router:7447",
              "--user", "agent1", "--password", "${AGENT1_PASSWORD}"]
    restart: on-failure

  agent2:
    <<: *pcm
    command: ["run", "${SCENARIO:-situation1}", "--condition", "${CONDITION:-dp3}", "--seed", "${SEED:-0}",
              "--run-id", "${RUN_ID:-compose}", "--out", "/runs/${RUN_ID:-compose}",
              "--service", "agent", "--agent", "agent2", "--connect", "tcp/router:7447",
              "--user", "agent2", "--password", "${AGENT2_PASSWORD}"]
    restart: on-failure
