"""Settings (pydantic), the default TOML and the systemd unit."""
