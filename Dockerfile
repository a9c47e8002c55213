# One image for every astro-teleop service; the command picks the service.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
WORKDIR /opt/astro-teleop
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
RUN pip install --no-cache-dir .
# Zenoh router, WebXR page (HTTPS + WebSocket), browser preview
EXPOSE 7447 8443 8080
ENTRYPOINT ["astro-teleop"]
CMD ["--help"]
