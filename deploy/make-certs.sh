#!/usr/bin/env bash
# Make a team's certificates: a CA, then one key + cert per member, named by its CN.
#   deploy/make-certs.sh DIR world=192.168.1.10 robot0=192.168.1.10 robot1=192.168.1.11 [router=IP]
# Each NAME=ADDR[,ADDR...] gets CN=NAME (what the ACL matches) and the addresses as
# subjectAltNames (what verify_name_on_connect checks). Copy DIR/ca.pem to every host and
# each NAME.pem/NAME.key only to the host that runs NAME. Keys never go into git.
set -euo pipefail
dir=${1:?usage: make-certs.sh DIR NAME=ADDR...}; shift
mkdir -p "$dir"; cd "$dir"
umask 077
if [ ! -f ca.key ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout ca.key -out ca.pem -days 825 -subj "/CN=rtt-team-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"
fi
for spec in "$@"; do
  name=${spec%%=*}; addrs=${spec#*=}
  san=""
  IFS=, read -ra list <<<"$addrs"
  for a in "${list[@]}"; do
    if [[ $a =~ ^[0-9.]+$ || $a == *:* ]]; then san+="IP:$a,"; else san+="DNS:$a,"; fi
  done
  printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' "${san%,}" > "$name.ext"
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout "$name.key" -out "$name.csr" -subj "/CN=$name"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial \
    -out "$name.pem" -days 825 -extfile "$name.ext"
  rm -f "$name.csr" "$name.ext"
  echo "$dir/$name.pem ($addrs)"
done
