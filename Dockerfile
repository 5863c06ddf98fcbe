# The robot / recorder image: the same `mrta` as on a workstation or a Raspberry Pi (aarch64
# wheels exist for eclipse-zenoh, msgpack and numpy). Build: docker build -t mrta:latest .
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY node ./node
COPY analysis ./analysis
COPY scenarios ./scenarios
COPY broker-configs ./broker-configs
RUN pip install --no-cache-dir .
ENTRYPOINT []
CMD ["mrta", "--help"]
