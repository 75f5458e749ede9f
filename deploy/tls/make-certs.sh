#!/bin/sh
# A throwaway certificate authority and certificates for deploy/router-tls.json5 (mutual TLS).
#
#   deploy/tls/make-certs.sh OUT_DIR
#
# writes into OUT_DIR (mode 0700; nothing here is ever committed):
#   ca.pem, ca-key.pem            the CA (keep ca-key.pem off the robot hosts)
#   router.pem, router-key.pem    the router's certificate (serverAuth) for ROUTER_SANS
#   NAME.pem, NAME-key.pem        one client certificate (clientAuth, CN=NAME) per CLIENTS entry
#
# Environment: ROUTER_SANS (default "IP:127.0.0.1,DNS:localhost"; add the router host's address,
# e.g. "IP:10.77.0.3,DNS:learning"), CLIENTS (default: every node and "operator"), DAYS (30).
# Keys are EC P-256 in PKCS#8, which Zenoh's TLS link (rustls) reads.
set -eu

out=${1:?usage: make-certs.sh OUT_DIR}
sans=${ROUTER_SANS:-IP:127.0.0.1,DNS:localhost}
clients=${CLIENTS:-sim_bridge teacher skeleton_replay smoother mapper perception executor learner sequencer recorder operator}
days=${DAYS:-30}

mkdir -p "$out"
chmod 700 "$out"
cd "$out"
umask 077

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

key ca-key.pem
openssl req -x509 -new -key ca-key.pem -out ca.pem -days "$days" -subj "/CN=lfd throwaway CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"

# sign NAME SUBJECT_ALT_NAMES EXTENDED_KEY_USAGE
sign() {
    key "$1-key.pem"
    openssl req -new -key "$1-key.pem" -out "$1.csr" -subj "/CN=$1"
    printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
        "$3" "$2" > "$1.ext"
    openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -out "$1.pem" \
        -days "$days" -extfile "$1.ext" 2>/dev/null
    rm -f "$1.csr" "$1.ext"
}

sign router "$sans" serverAuth
for name in $clients; do
    sign "$name" "DNS:$name" clientAuth
done
rm -f ca.srl
chmod 644 ./*.pem
chmod 600 ./*-key.pem
echo "certificates in $out: CA, router ($sans), clients: $clients"
