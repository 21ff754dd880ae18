# One robot's gateway on its own machine, in a container (docs/robots.md, section 9).
#
#   BODY=agent1 ROUTER=192.168.1.10 RUN_ID=lab1 docker compose -f compose/gateway.yml up
#
# compose/robots/ holds the robots file (robots.toml, with its marker map and camera files) and this
# body's credentials file, gateway-<BODY>: the launcher's printed one for a run on its embedded router,
# or compose/zenoh/credentials/gateway-<BODY> for the compose router.  The container shares the host's
# network: the robot answers at 172.31.1.1 on the host's Wi-Fi.  Scenario, condition, seed and run id
# must be the run's.
services:
  gateway:
    build: { context: .., dockerfile: compose/Dockerfile, args: { EXTRAS: "[cozmo]" } }
    image: pcm-gateway:latest
    network_mode: host
    volumes: ["./robots:/robots:ro"]
    command: ["run", "${SCENARIO:-situation1}", "--condition", "${CONDITION:-dp3}", "--seed", "${SEED:-0}",
              "--run-id", "${RUN_ID:-compose}", "--service", "gateway", "--agent", "${BODY:-agent1}",
              "--robots", "/robots/robots.toml", "--connect", "tcp/${ROUTER:-127.0.0.1}:7447",
              "--credentials", "/run/secrets/gateway"]
    secrets: [gateway]
    restart: on-failure

secrets:
  gateway: { file: "./robots/gateway-${BODY:-agent1}" }
