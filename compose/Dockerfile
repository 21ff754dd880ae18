# The pcm services image: one image, every service chosen by its command.
# EXTRAS: optional dependencies, e.g. "[cozmo]" for a robot's gateway (compose/gateway.yml).
FROM python:3.11-slim
ARG EXTRAS=""
WORKDIR /opt/pcm
COPY pyproject.toml README.md ./
COPY pcm_lib ./pcm_lib
COPY services ./services
RUN pip install --no-cache-dir ".${EXTRAS}"
ENTRYPOINT ["pcm"]
