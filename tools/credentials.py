"""`forcefield credentials`: fresh secrets for the secure deploy, certificates for TLS.

The configs in deploy/zenoh/secure/ ship with placeholder passwords (`change-me-<identity>`)
that no service accepts. This writes a random secret per identity into the router's
dictionaries (users-dev.txt, users-chair.txt) and into that identity's client config, all
readable by this user only (mode 0600). Identities that are off by default
(remote-driver) get credentials only with `--enable`. Run again to rotate every secret.

`--tls` also makes the chair's own certificate authority with the OpenSSL command line
(deploy/zenoh/secure-tls/certs/: ca.pem and ca.key, kept across runs), a certificate for
the router (its names: localhost, 127.0.0.1 and every `--router-host`) and one per identity
with the identity as its common name, which is what the TLS routers' access control
matches. A client without a certificate from this CA is refused.

By default the files are written in place (the deployment's copy of deploy/zenoh/);
`--out DIR` writes a provisioned copy under DIR instead (DIR/secure, DIR/secure-tls), with
every path inside pointing into it. Nothing secret is printed.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import re
import secrets
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from shared.config import REPO_ROOT
from tools import identities as ids

DAYS = 825  # the longest validity TLS clients commonly accept for a leaf certificate
SECRET_FILE_MODE = 0o600


def _write_secret(path: Path, text: str) -> None:
    """Write `text` readable by this user only (the file is created with that mode)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, SECRET_FILE_MODE)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, SECRET_FILE_MODE)
    os.replace(tmp, path)


def _repath(text: str, out: Path | None) -> str:
    """Point the configs' deploy/zenoh/... paths into `out` (absolute) when copying."""
    if out is None:
        return text
    return text.replace(f'"{ids.REPO_PREFIX}/', f'"{out.resolve()}/')


def enabled(extra: list[str]) -> list[ids.Identity]:
    return [i for i in ids.IDENTITIES if i.enabled or i.name in extra]


def provision_passwords(src: Path, out: Path | None, extra: list[str]) -> dict[str, Path]:
    """Secrets into the dictionaries and client configs; returns the files by name."""
    dst = (out or src) / "secure"
    dst.mkdir(parents=True, exist_ok=True)
    chosen = enabled(extra)
    secret = {i.name: secrets.token_urlsafe(24) for i in chosen}
    written: dict[str, Path] = {}
    for profile in ids.PROFILES:
        lines = [f"{i.name}:{secret[i.name]}\n" for i in ids.in_profile(profile) if i in chosen]
        path = dst / f"users-{profile}.txt"
        _write_secret(path, "".join(lines))
        written[f"users-{profile}"] = path
        router = dst / f"router-{profile}.json5"
        text = _repath((src / "secure" / router.name).read_text(), out)
        if router != src / "secure" / router.name:
            router.write_text(text)
        written[f"router-{profile}"] = router
    for i in ids.IDENTITIES:
        text = _repath((src / "secure" / f"{i.name}.json5").read_text(), out)
        path = dst / f"{i.name}.json5"
        if i.name in secret:
            text = re.sub(
                r'("password":\s*")[^"]*(")',
                lambda m, s=secret[i.name]: m.group(1) + s + m.group(2),
                text,
            )
            _write_secret(path, text)
        elif path != src / "secure" / path.name:
            path.write_text(text)  # still the placeholder: refused until enabled
        written[i.name] = path
    return written


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise SystemExit(
            "forcefield credentials: --tls needs the openssl command (apt install openssl)"
        )
    r = subprocess.run([exe, *args], capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"forcefield credentials: openssl {args[0]} failed: {r.stderr.strip()}")


def _san(hosts: list[str]) -> str:
    names = []
    for h in hosts:
        try:
            names.append(f"IP:{ipaddress.ip_address(h)}")
        except ValueError:
            names.append(f"DNS:{h}")
    return ",".join(dict.fromkeys(names))


def _key_and_cert(certs: Path, name: str, hosts: list[str], days: int, work: Path) -> None:
    key, csr, pem = certs / f"{name}.key", work / f"{name}.csr", certs / f"{name}.pem"
    _openssl(
        "req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}",
    )  # fmt: skip
    os.chmod(key, SECRET_FILE_MODE)
    ext = work / f"{name}.ext"
    ext.write_text(
        "basicConstraints=critical,CA:FALSE\n"
        "keyUsage=critical,digitalSignature\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
        f"subjectAltName={_san(hosts)}\n"
    )
    _openssl(
        "x509", "-req", "-in", str(csr), "-CA", str(certs / "ca.pem"), "-CAkey",
        str(certs / "ca.key"), "-set_serial", str(secrets.randbits(63)), "-days", str(days),
        "-sha256", "-extfile", str(ext), "-out", str(pem),
    )  # fmt: skip


def provision_tls(
    src: Path, out: Path | None, extra: list[str], hosts: list[str], days: int
) -> dict[str, Path]:
    dst = (out or src) / "secure-tls"
    certs = dst / "certs"
    certs.mkdir(parents=True, exist_ok=True)
    os.chmod(certs, 0o700)
    if not (certs / "ca.key").exists():
        _openssl(
            "req", "-x509", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
            "-nodes", "-keyout", str(certs / "ca.key"), "-out", str(certs / "ca.pem"),
            "-days", str(days * 4), "-sha256", "-subj", "/CN=forcefield chair CA",
            "-addext", "basicConstraints=critical,CA:TRUE",
            "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        )  # fmt: skip
        os.chmod(certs / "ca.key", SECRET_FILE_MODE)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        _key_and_cert(certs, "router", ["localhost", "127.0.0.1", *hosts], days, work)
        for i in enabled(extra):
            _key_and_cert(certs, i.name, [i.name], days, work)
    written = {"ca": certs / "ca.pem"}
    for name in [f"router-{p}" for p in ids.PROFILES] + [i.name for i in ids.IDENTITIES]:
        path = dst / f"{name}.json5"
        if out is not None:
            path.write_text(_repath((src / "secure-tls" / path.name).read_text(), out))
        written[name] = path
    return written


def main(argv: list[str] | None = None) -> int:
    off = [i.name for i in ids.IDENTITIES if not i.enabled]
    p = argparse.ArgumentParser(
        prog="forcefield credentials",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--out", type=Path, help="write a provisioned copy here instead of in deploy/zenoh/"
    )
    p.add_argument(
        "--enable",
        action="append",
        default=[],
        choices=off,
        help="also give credentials to an identity that is off by default (repeatable)",
    )
    p.add_argument("--tls", action="store_true", help="also make the CA and the certificates")
    p.add_argument(
        "--router-host",
        action="append",
        default=[],
        metavar="HOST",
        help="a name or address clients reach the router by (TLS; repeatable)",
    )
    p.add_argument("--days", type=int, default=DAYS, help=f"certificate validity (default {DAYS})")
    args = p.parse_args(argv)
    src = ids.ZENOH_DIR
    provision_passwords(src, args.out, args.enable)
    where = (args.out or src).resolve()
    names = ", ".join(i.name for i in enabled(args.enable))
    print(
        f"forcefield credentials: new secrets for {names} in {where}/secure (mode 0600)",
        file=sys.stderr,
    )
    if args.tls:
        provision_tls(src, args.out, args.enable, args.router_host, args.days)
        print(
            f"forcefield credentials: CA and certificates in {where}/secure-tls/certs",
            file=sys.stderr,
        )
    if args.out is None and (REPO_ROOT / ".git").exists():
        print(
            "forcefield credentials: these files are tracked by git in this checkout; do not"
            " commit them (`git checkout deploy/zenoh/secure` puts the placeholders back)",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
