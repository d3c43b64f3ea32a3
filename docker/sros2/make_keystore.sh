#!/usr/bin/env bash
# Make (or update) the SROS2 keystore of docker/compose.sros2.yaml with openssl: what
# `ros2 security create_keystore` + `create_enclave` + `create_permission` do, for hosts without
# the ros2 security CLI.
#
#   docker/sros2/make_keystore.sh [--domain ID] [--days N] [KEYSTORE]   (default docker/sros2/keystore)
#
# sros2's layout:
#   KEYSTORE/public/{identity_ca,permissions_ca}.cert.pem     the two CAs (P-256, ECDSA-SHA256)
#   KEYSTORE/private/{identity_ca,permissions_ca}.key.pem     their keys: never leave this machine
#   KEYSTORE/enclaves/governance.{xml,p7s}                    the domain's rules, signed by the permissions CA
#   KEYSTORE/enclaves/<name>/  cert.pem key.pem               the enclave's identity (CN=/<name>), from the identity CA
#                              permissions.{xml,p7s}          what it may publish/subscribe, signed by the permissions CA
#                              identity_ca.cert.pem permissions_ca.cert.pem governance.p7s
# The last three are copies (sros2 makes symlinks), so one enclave folder is all a host needs:
# compose.sros2.yaml mounts each service's own folder and nothing else.
#
# The enclaves and their permissions come from policy.xml (rendered by dds_policy.py). Run again
# after editing the policy: the CAs and the enclaves' keys are kept, governance and permissions are
# rendered and signed again, a new enclave gets its key. ROS_DOMAIN_ID must be the deployment's
# (compose.yaml's default is 42): the governance and permissions name that one domain.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
PYTHON="${PYTHON:-python3}"
POLICY="${SROS2_POLICY:-$HERE/policy.xml}"
DOMAIN="${ROS_DOMAIN_ID:-42}"
DAYS=365
KEYSTORE="$HERE/keystore"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --domain) DOMAIN="$2"; shift 2 ;;
    --days) DAYS="$2"; shift 2 ;;
    -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
    -*) echo "error: unknown option $1" >&2; exit 2 ;;
    *) KEYSTORE="$1"; shift ;;
  esac
done
[[ "$DOMAIN" =~ ^[0-9]+$ ]] || { echo "error: --domain must be a number, got '$DOMAIN'" >&2; exit 2; }
[[ "$DAYS" =~ ^[0-9]+$ && "$DAYS" -gt 0 ]] || { echo "error: --days must be a positive number, got '$DAYS'" >&2; exit 2; }
command -v openssl >/dev/null || { echo "error: openssl not found" >&2; exit 2; }

umask 077
mkdir -p "$KEYSTORE/public" "$KEYSTORE/private" "$KEYSTORE/enclaves"
chmod 700 "$KEYSTORE/private"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT

# Valid from a day ago (hosts whose clocks lag still accept the certificates, as sros2 does) for DAYS days.
START_S=$(( $(date -u +%s) - 86400 ))
END_S=$(( START_S + 86400 + DAYS * 86400 ))
asn1_time() { date -u -d "@$1" +%y%m%d%H%M%SZ; }
iso_time() { date -u -d "@$1" +%Y-%m-%dT%H:%M:%S; }

# `openssl ca` (not `x509 -req`) because it sets the start date; a throw-away database.
mkdir -p "$WORK/new"
: > "$WORK/index.txt"
cat > "$WORK/ca.cnf" <<EOF
[ ca ]
default_ca = hpf
[ hpf ]
database = $WORK/index.txt
new_certs_dir = $WORK/new
serial = $WORK/serial
default_md = sha256
policy = by_name
unique_subject = no
email_in_dn = no
copy_extensions = none
[ by_name ]
commonName = supplied
[ ca_ext ]
basicConstraints = critical, CA:true, pathlen:1
subjectKeyIdentifier = hash
[ enclave_ext ]
basicConstraints = CA:false
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
EOF

quiet() {  # run a command; show what it said only when it fails
  local out
  if ! out="$("$@" 2>&1)"; then
    echo "error: $1 failed:" >&2
    echo "$out" >&2
    return 1
  fi
}

new_key() {  # prime256v1, as DDS Security's builtin plugins ask (PKCS#8 PEM, as sros2 writes)
  quiet openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -pkeyopt ec_param_enc:named_curve -out "$1"
  chmod 600 "$1"
}

issue() {  # issue KEY SUBJECT_CN OUT EXTENSIONS [CA_CERT CA_KEY]: a certificate; self-signed without a CA
  local subject
  subject="/CN=${2//\//\\/}"  # a '/' in the CN (an enclave path) is escaped for -subj
  quiet openssl req -new -key "$1" -subj "$subject" -out "$WORK/req.csr"
  if [[ $# -eq 4 ]]; then
    quiet openssl ca -config "$WORK/ca.cnf" -batch -notext -rand_serial -selfsign -keyfile "$1" \
      -startdate "$(asn1_time "$START_S")" -enddate "$(asn1_time "$END_S")" -extensions "$4" \
      -in "$WORK/req.csr" -out "$3"
  else
    quiet openssl ca -config "$WORK/ca.cnf" -batch -notext -rand_serial -cert "$5" -keyfile "$6" \
      -startdate "$(asn1_time "$START_S")" -enddate "$(asn1_time "$END_S")" -extensions "$4" \
      -in "$WORK/req.csr" -out "$3"
  fi
  chmod 644 "$3"
}

sign() {  # sign IN OUT: S/MIME, detached, text, by the permissions CA: what sros2 writes and Fast DDS reads
  quiet openssl smime -sign -text -md sha256 -in "$1" -out "$2" \
    -signer "$KEYSTORE/public/permissions_ca.cert.pem" -inkey "$KEYSTORE/private/permissions_ca.key.pem"
  chmod 644 "$2"
}

MADE=0  # new certificates this run
for ca in identity_ca permissions_ca; do
  key="$KEYSTORE/private/$ca.key.pem" cert="$KEYSTORE/public/$ca.cert.pem"
  if [[ ! -s "$key" || ! -s "$cert" ]]; then
    new_key "$key"
    issue "$key" "hpf-nav ${ca/_ca/} CA" "$cert" ca_ext
    MADE=$(( MADE + 1 ))
    echo "made $ca"
  fi
done

"$PYTHON" "$HERE/dds_policy.py" governance --domain "$DOMAIN" > "$KEYSTORE/enclaves/governance.xml"
sign "$KEYSTORE/enclaves/governance.xml" "$KEYSTORE/enclaves/governance.p7s"
chmod 644 "$KEYSTORE/enclaves/governance.xml"

ENCLAVES="$("$PYTHON" "$HERE/dds_policy.py" enclaves "$POLICY")"
for enclave in $ENCLAVES; do
  dir="$KEYSTORE/enclaves/${enclave#/}"
  mkdir -p "$dir"
  chmod 755 "$dir"
  if [[ ! -s "$dir/key.pem" || ! -s "$dir/cert.pem" ]]; then
    new_key "$dir/key.pem"
    issue "$dir/key.pem" "$enclave" "$dir/cert.pem" enclave_ext \
      "$KEYSTORE/public/identity_ca.cert.pem" "$KEYSTORE/private/identity_ca.key.pem"
    MADE=$(( MADE + 1 ))
  fi
  # the grant is valid while the certificate is (sros2 takes the dates from cert.pem the same way)
  not_before="$(date -u -d "$(openssl x509 -noout -startdate -in "$dir/cert.pem" | cut -d= -f2)" +%Y-%m-%dT%H:%M:%S)"
  not_after="$(date -u -d "$(openssl x509 -noout -enddate -in "$dir/cert.pem" | cut -d= -f2)" +%Y-%m-%dT%H:%M:%S)"
  "$PYTHON" "$HERE/dds_policy.py" permissions "$POLICY" "$enclave" --domain "$DOMAIN" \
    --not-before "$not_before" --not-after "$not_after" > "$dir/permissions.xml"
  chmod 644 "$dir/permissions.xml"
  sign "$dir/permissions.xml" "$dir/permissions.p7s"
  for public in identity_ca.cert.pem permissions_ca.cert.pem; do
    install -m 644 "$KEYSTORE/public/$public" "$dir/$public"
  done
  install -m 644 "$KEYSTORE/enclaves/governance.p7s" "$dir/governance.p7s"
  echo "enclave $enclave: $dir"
done
if [[ $MADE -gt 0 ]]; then
  echo "$MADE new certificates, valid $(iso_time "$START_S")Z to $(iso_time "$END_S")Z"
fi
echo "keystore $KEYSTORE: domain $DOMAIN, governance and permissions signed"
echo "keep $KEYSTORE/private on this machine; give each host only the enclaves/<name> folders it runs"
