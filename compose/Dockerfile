# The pcm services image: one image, every service chosen by its command.
FROM python:3.11-slim
WORKDIR /opt/pcm
COPY pyproject.toml README.md ./
COPY pcm_lib ./pcm_lib
COPY services ./services
RUN pip install --no-cache-dir .
ENTRYPOINT ["pcm"]
