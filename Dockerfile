# plantbake: slim Python base + Mesa's headless EGL (llvmpipe), PoCL comes from the wheel.
# Steps mirror the README's install command (cannot be built on the dev machines: no engine).
# On a CPU newer than the wheel's PoCL knows (an AMD Zen 5: docs/transfer.md, "When PoCL does not
# know the CPU") run `bash .ci/pocl` in the container once, or bake with `--backend embree`.
FROM python:3.11-slim

RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libgomp1 redis-server \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/plantbake
COPY . .
RUN python3 -m pip install --no-cache-dir -e .

ENTRYPOINT ["plantbake"]
CMD ["--help"]
