#!/usr/bin/env bash
# Makes a throwaway CA, a server certificate for localhost/127.0.0.1/::1 and a client certificate
# signed by it, for the TLS tests (never for a real deployment: docs/deploy.md says how).
#
#   tests/tls/make_test_certs.sh DIR
# writes DIR/{ca.crt,ca.key,server.crt,server.key,client.crt,client.key,other-ca.crt}.
set -euo pipefail
dir="${1:?usage: make_test_certs.sh DIR}"
mkdir -p "$dir"
cd "$dir"
q() { "$@" >/dev/null 2>&1 || { echo "make_test_certs: failed: $*" >&2; exit 1; }; }
q openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj "/CN=driftlab test CA" \
  -keyout ca.key -out ca.crt
q openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj "/CN=another CA" \
  -keyout other-ca.key -out other-ca.crt
printf 'subjectAltName=DNS:localhost,IP:127.0.0.1,IP:::1\nextendedKeyUsage=serverAuth\n' > server.ext
q openssl req -newkey rsa:2048 -nodes -subj "/CN=localhost" -keyout server.key -out server.csr
q openssl x509 -req -in server.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 2 \
  -extfile server.ext -out server.crt
printf 'extendedKeyUsage=clientAuth\n' > client.ext
q openssl req -newkey rsa:2048 -nodes -subj "/CN=driftlab test client" -keyout client.key -out client.csr
q openssl x509 -req -in client.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 2 \
  -extfile client.ext -out client.crt
rm -f ./*.csr ./*.ext ./*.srl
chmod 600 ./*.key
