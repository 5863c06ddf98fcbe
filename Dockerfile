# The robot / recorder / router image: the same `mrta` as on a workstation or a Raspberry Pi
# (aarch64 wheels exist for every dependency). The project lives in its own venv, so the image
# builds the same on the official Python image (the default) and on a plain Debian base that
# has python3 and python3-venv (bookworm's Python is 3.11), e.g. one made with debootstrap:
#   docker build -t mrta:latest .
#   podman build --build-arg BASE=localhost/mrta-base:bookworm -t mrta:latest .
ARG BASE=python:3.11-slim
FROM ${BASE}
RUN python3 -m venv /opt/mrta
ENV PATH=/opt/mrta/bin:$PATH PYTHONUNBUFFERED=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY node ./node
COPY analysis ./analysis
# PIP_ARGS: extra pip options, e.g. "--no-index --find-links /wheels" with a wheelhouse mounted there
ARG PIP_ARGS=""
RUN pip install --no-cache-dir --disable-pip-version-check $PIP_ARGS .
COPY scenarios ./scenarios
COPY broker-configs ./broker-configs
ENTRYPOINT []
CMD ["mrta", "--help"]
